from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from dloshape import CABLES, DataError
from dloshape.cli import main
from dloshape.data.collect import CollectConfig, collect
from dloshape.data.store import EPISODE_FIELDS, load_episodes, read_info
from dloshape.sim import DEFAULT_COMMAND_BOUND

TINY = {"episodes": 4, "duration": 1.0, "fps": 20.0, "seed": 3}


def _tiny(**kw) -> CollectConfig:  # type: ignore[no-untyped-def]
    return CollectConfig(cable=CABLES["original"], **{**TINY, **kw})


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    collect(_tiny(), path, workers=1, progress=False)
    return path


def _same_data(a: Path, b: Path) -> None:
    ea, eb = load_episodes(a), load_episodes(b)
    assert len(ea) == len(eb)
    for x, y in zip(ea, eb, strict=True):
        for name in EPISODE_FIELDS:
            assert np.array_equal(x[name], y[name]), name


def test_shapes_and_attributes(reference: Path) -> None:
    info = read_info(reference)
    assert info.episodes == 4 and info.frames_per_episode == 20 and info.frames == 80
    assert info.fps == 20.0 and info.nodes == 24 and info.seed == 3
    assert info.cable == CABLES["original"].to_dict()
    assert info.generator["motion"]["command_bound"] == DEFAULT_COMMAND_BOUND
    with h5py.File(reference) as f:
        assert f.attrs["format_version"] == 1 and f.attrs["package_version"]
        ep = f["episodes"]["000000"]
        assert ep["positions"].shape == (20, 24, 3) and ep["velocities"].shape == (20, 24, 3)
        assert ep["joint_positions"].shape == (20, 12) and ep["commands"].shape == (20, 12)
        assert ep["time"].shape == (20,)
        np.testing.assert_allclose(np.diff(ep["time"][()]), 0.05, atol=1e-9)
    for episode in load_episodes(reference):
        assert np.abs(episode["commands"]).max() <= DEFAULT_COMMAND_BOUND + 1e-6
        assert np.abs(episode["commands"]).max() > 0.05  # the arms really move
        # The measured joint motion follows the recorded commands (one frame later).
        moved = np.diff(episode["joint_positions"], axis=0)
        expected = episode["commands"][:-1] * 0.05
        assert np.abs(moved - expected).max() < 0.01
    with h5py.File(reference) as f:
        assert "stats" not in f  # statistics over all episodes would leak validation data into training


def test_same_seed_same_data_whatever_the_workers(reference: Path, tmp_path: Path) -> None:
    collect(_tiny(), tmp_path / "two.h5", workers=2, progress=False)
    _same_data(reference, tmp_path / "two.h5")


def test_other_seed_other_data(reference: Path, tmp_path: Path) -> None:
    collect(_tiny(seed=4, episodes=1), tmp_path / "other.h5", workers=1, progress=False)
    a, b = load_episodes(reference)[0], load_episodes(tmp_path / "other.h5")[0]
    assert not np.array_equal(a["positions"], b["positions"])


def _cli(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "dloshape.cli", "collect", "--episodes", "4", "--duration", "1", "--seed", "3",
            "--workers", "1", "--quiet", "--out", str(out), *extra]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_interrupted_collection_resumes(reference: Path, tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "resumed.h5"
    parts = tmp_path / "resumed.h5.parts"
    proc = subprocess.Popen(_cli(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    finished = "ep" + "[0-9]" * 6 + ".npz"  # not the .tmp.npz of an episode being written
    while time.time() < deadline and len(list(parts.glob(finished))) < 2:
        time.sleep(0.02)
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    kept = len(list(parts.glob(finished)))
    if out.exists():
        pytest.skip("the run finished before it could be interrupted")
    assert 2 <= kept < 4
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "interrupted" in err
    done = subprocess.run(_cli(out), capture_output=True, text=True, timeout=300, check=True)
    assert f"{4 - kept} now, {kept} resumed" in done.stdout
    assert not parts.exists()
    _same_data(reference, out)


def test_resume_with_other_settings_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "x.h5"
    parts = tmp_path / "x.h5.parts"
    parts.mkdir()
    (parts / "manifest.json").write_text('{"episodes": 99}')
    with pytest.raises(DataError, match="other settings"):
        collect(_tiny(), out, workers=1, progress=False)


def test_complete_file_is_not_redone(reference: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["collect", "--episodes", "4", "--duration", "1", "--seed", "3", "--workers", "1", "--quiet",
                 "--out", str(reference)])
    assert code == 0 and "nothing to do" in capsys.readouterr().out


def test_existing_file_with_other_settings_is_kept(reference: Path) -> None:
    before = reference.read_bytes()
    with pytest.raises(DataError, match="other settings"):
        collect(_tiny(seed=9), reference, workers=1, progress=False)
    assert reference.read_bytes() == before


def test_custom_cable(tmp_path: Path) -> None:
    out = tmp_path / "custom.h5"
    assert main(["collect", "--episodes", "1", "--duration", "0.5", "--length", "0.4", "--segments", "10",
                 "--nodes", "16", "--workers", "1", "--quiet", "--out", str(out)]) == 0
    info = read_info(out)
    assert info.nodes == 16 and info.cable["segments"] == 10
    assert info.cable["length"] == 0.4 and info.cable["source"] == "custom"


def test_bad_settings_are_one_line_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["collect", "--fps", "30", "--out", str(tmp_path / "a.h5")]) == 2
    assert "multiple" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # argparse checks the range: its own one-line usage error
        main(["collect", "--segments", "0", "--out", str(tmp_path / "a.h5")])
    assert exit_.value.code == 2 and "--segments: must be an integer in 3..200" in capsys.readouterr().err


def test_ray_backend_gives_the_same_data(reference: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    collect(_tiny(), tmp_path / "ray.h5", workers=2, backend="ray", progress=False)
    _same_data(reference, tmp_path / "ray.h5")


@pytest.mark.parametrize("name", ["real_original", "real_longer", "shorter", "less_nodes"])
def test_collection_works_for_other_presets(tmp_path: Path, name: str) -> None:
    out = tmp_path / f"{name}.h5"
    collect(CollectConfig(cable=CABLES[name], episodes=2, duration=1.0, seed=5), out, workers=1, progress=False)
    assert read_info(out).nodes == CABLES[name].n_nodes


def test_overwrite_discards_an_unfinished_run_with_other_settings(tmp_path: Path) -> None:
    out = tmp_path / "x.h5"
    parts = tmp_path / "x.h5.parts"
    parts.mkdir()
    (parts / "manifest.json").write_text('{"episodes": 99}')
    collect(_tiny(episodes=1), out, workers=1, progress=False, overwrite=True)
    assert read_info(out).episodes == 1 and not parts.exists()


def test_a_damaged_journal_entry_is_collected_again(reference: Path, tmp_path: Path) -> None:
    from dloshape.data.collect import _Journal, run_episode

    config = _tiny()
    out = tmp_path / "damaged.h5"
    journal = _Journal(out, config.settings())
    for index in (0, 1):
        journal.save(run_episode(config, index))
    entry = journal.dir / "ep000001.npz"
    entry.write_bytes(entry.read_bytes()[:200])  # cut short, as by a full disk or a copy
    with pytest.warns(UserWarning, match="ep000001.npz: a damaged journal entry; episode 1 is collected again"):
        result = collect(config, out, workers=1, progress=False)
    assert (result.collected_now, result.resumed) == (3, 1)
    _same_data(reference, out)


def test_journal_entries_of_another_seed_are_refused_without_the_manifest(tmp_path: Path) -> None:
    """Issue 29: with manifest.json gone, a seed-6 collect resumed seed-5 entries ("10 now, 20 resumed")."""
    from dloshape.data.collect import _Journal, run_episode

    out = tmp_path / "x.h5"
    five = _tiny(seed=5, episodes=2)
    journal = _Journal(out, five.settings())
    journal.save(run_episode(five, 0))
    (journal.dir / "manifest.json").unlink()
    with pytest.raises(DataError, match=r"x.h5.parts: ep000000.npz is from a collection with other settings"):
        collect(_tiny(seed=6, episodes=2), out, workers=1, progress=False)
    assert (journal.dir / "ep000000.npz").exists() and not out.exists()  # nothing lost, nothing mixed
    result = collect(_tiny(seed=6, episodes=2), out, workers=1, progress=False, overwrite=True)
    assert (result.collected_now, result.resumed) == (2, 0) and read_info(out).seed == 6
    own = _Journal(tmp_path / "y.h5", five.settings())
    own.save(run_episode(five, 0))
    (own.dir / "manifest.json").unlink()
    resumed = collect(five, tmp_path / "y.h5", workers=1, progress=False)
    assert (resumed.collected_now, resumed.resumed) == (1, 1)  # its own entries still resume, by their stamp


def test_a_collection_where_every_attempt_diverges_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 29: --mass 1e9 exited 0 with a 0-episode file and left MuJoCo's MUJOCO_LOG.TXT in the folder."""
    import dataclasses

    monkeypatch.chdir(tmp_path)
    cable = dataclasses.replace(CABLES["original"], name="heavy", source="custom", mass=1e9)
    config = CollectConfig(cable=cable, episodes=1, duration=0.5, seed=0)
    with pytest.raises(DataError, match=r"every attempt of all 1 episode\(s\) was dropped \(.*diverged"):
        collect(config, tmp_path / "d.h5", workers=1, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no file, no journal, no MuJoCo log


def test_a_resume_that_only_rebuilds_the_file_says_so(reference: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 29: after a kill during the final write, the resume rebuilt the file and said "nothing to do"."""
    from dloshape.data.collect import _Journal, run_episode

    config = _tiny(episodes=1)
    out = tmp_path / "cut.h5"
    journal = _Journal(out, config.settings())
    journal.save(run_episode(config, 0))  # every episode journalled; the final file was never renamed into place
    args = ["collect", "--episodes", "1", "--duration", "1", "--seed", "3", "--workers", "1", "--quiet", "--out",
            str(out)]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "written from the journal of the interrupted run (1 resumed, none collected now)" in first, first
    assert "nothing to do" not in first and read_info(out).episodes == 1
    assert main(args) == 0
    assert "already complete (1 episodes); nothing to do" in capsys.readouterr().out
