from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dloshape.experiments.campaign import TrialRecord, table3_markdown, trial_key
from dloshape.experiments.presets import PAPER_TABLE3, TABLE3_PRESETS, Table3Preset, paper_protocol


def test_table3_markdown_counts_targets_trials_and_successes() -> None:
    preset = Table3Preset(rows=(("original", "mpc"), ("shorter", "mpc+ol")), targets=2, trials=2,
                          protocol=paper_protocol(5.0))
    def record(target: int, trial: int, success: bool, error: float, time_s: float) -> TrialRecord:
        return TrialRecord(trial_key("original", "mpc", target, trial), "original", "mpc", target, trial, "index",
                           success, None if success else "timeout", error, time_s, round(time_s / 0.05), 1.0)

    rows = [record(0, 0, True, 0.038, 10.0), record(0, 1, True, 0.036, 12.0), record(1, 0, False, 0.09, 5.0)]
    md = table3_markdown(rows, preset, "test")
    assert "| original | mpc | 1/2 (9/10) | 2/3 (25/30) | 0.0370 (0.0381) | 11.00 (11.47) |" in md
    assert "| shorter | mpc+ol | 0/2 (7/10) | 0/0 (15/30) | — (0.0387) | — (19.51) |" in md
    assert '"timeout": 1' in md


def test_presets_cover_every_row_of_table3() -> None:
    assert len(PAPER_TABLE3) == 16
    assert set(PAPER_TABLE3) <= set(TABLE3_PRESETS["paper"].rows)
    # Beyond the paper's rows, only the two baselines on the original cable.
    assert set(TABLE3_PRESETS["paper"].rows) - set(PAPER_TABLE3) == {("original", "jacobian"), ("original", "oracle")}
    realtime = TABLE3_PRESETS["realtime"]
    assert (realtime.protocol.latency, realtime.protocol.noise, realtime.targets_from) == (1, 0.003, "dataset")
    assert TABLE3_PRESETS["paper"].targets == 10 and TABLE3_PRESETS["paper"].trials == 3
    assert trial_key("original", "mpc", 1, 2) == "original|mpc|t1|s2"


@pytest.mark.slow  # a whole campaign, end to end: make test-all
def test_table3_and_interpolation_campaigns_end_to_end(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import pytest as _pytest

    from dloshape.experiments import campaign
    from dloshape.pretrained import default_checkpoint

    tiny = Table3Preset(rows=(("original", "mpc"), ("less_nodes", "mpc+i")), targets=1, trials=1,
                        protocol=paper_protocol(0.1))
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", tiny)
    md = campaign.run_table3("quick", tmp_path / "t3", checkpoint=default_checkpoint(), workers=1, quiet=True)
    text = md.read_text()
    assert "| original | mpc |" in text and "| less_nodes | mpc+i |" in text
    lines = (tmp_path / "t3" / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2
    campaign.run_table3("quick", tmp_path / "t3", checkpoint=default_checkpoint(), workers=1, quiet=True)
    assert (tmp_path / "t3" / "results.jsonl").read_text().splitlines() == lines  # resumed: nothing rerun
    md = campaign.run_interpolation_comparison("quick", tmp_path / "ip", checkpoint=default_checkpoint(), workers=1,
                                               quiet=True)
    text = md.read_text()
    assert "| more_nodes | 28 | index |" in text and "| less_nodes | arclength |" in text
    from dloshape import ConfigError

    with _pytest.raises(ConfigError, match="preset"):
        campaign.run_table3("huge", tmp_path)


def test_table4_in_the_simulator_runs_at_the_models_rate_on_perceived_shapes(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import json

    import pytest as _pytest

    from dloshape import ConfigError
    from dloshape.experiments import campaign
    from dloshape.experiments.presets import PAPER_TABLE4, TABLE4_PRESETS
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.checkpoint import save_checkpoint
    from dloshape.pretrained import default_checkpoint

    assert set(TABLE4_PRESETS["paper"].rows) == set(PAPER_TABLE4) and TABLE4_PRESETS["paper"].protocol.tolerance == 0.03
    ckpt = tmp_path / "five.pt"
    import torch

    torch.manual_seed(0)  # the untrained model's commands, so the trials, must not depend on earlier tests
    save_checkpoint(ckpt, build_model(ModelSpec("timeseries", "pos", 2, 7, hidden=8, layers=1)).eval(), fps=5.0)
    tiny = Table3Preset(rows=(("real_original", "mpc"), ("real_less_nodes", "mpc+i")), targets=1, trials=1,
                        protocol=paper_protocol(0.4, 0.03))
    monkeypatch.setitem(campaign.TABLE4_PRESETS, "quick", tiny)
    md = campaign.run_table4("quick", tmp_path / "t4", checkpoint=ckpt, workers=1, quiet=True)
    assert "| real_original | mpc | 0/1 (4/5) | 0/1 (12/15) |" in md.read_text()
    rows = [json.loads(x) for x in (tmp_path / "t4" / "results.jsonl").read_text().splitlines()]
    assert [r["steps"] for r in rows] == [2, 2]  # 0.4 s at 5 Hz: the loop ran at the model's 5 fps
    assert all(r["failure"] == "timeout" for r in rows)
    summary = json.loads((tmp_path / "t4" / "summary.json").read_text())
    assert summary["trials"] == len(rows) and summary["successes"] == sum(r["success"] for r in rows)
    with _pytest.raises(ConfigError, match="7 nodes"):
        campaign.run_table4("quick", tmp_path / "x", checkpoint=default_checkpoint(), workers=1, quiet=True)
    with _pytest.raises(ConfigError, match="needs --checkpoint"):
        campaign.run_table4("quick", tmp_path / "x", workers=1, quiet=True)


def test_a_trial_on_two_fast_threads_gives_torch_its_threads_back() -> None:
    import numpy as np
    import torch

    from dloshape.control.loop import TrialConfig, run_trial
    from dloshape.experiments.targets import make_target, start_trial
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint
    from dloshape.sim import CABLES, DualArmCableEnv

    model = load_model(default_checkpoint())
    env = DualArmCableEnv(CABLES["original"])
    target = make_target(CABLES["original"], 0).positions
    before = torch.get_num_threads()
    results = [run_trial(env, model, target, TrialConfig(time_limit=0.15, fast_threads=t),
                         start=start_trial(env, 0)).errors for t in (1, 2)]
    assert torch.get_num_threads() == before
    np.testing.assert_allclose(results[0], results[1], atol=1e-6)  # same decisions on one or two threads


def test_a_resumed_campaign_with_other_settings_never_reuses_their_trials(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    # Issue 15: the journal was keyed by cable/method/target/trial only, so another checkpoint or
    # time limit in the same --out silently reused the first run's trials.
    import json
    import shutil

    from dloshape.experiments import campaign
    from dloshape.pretrained import default_checkpoint

    tiny = Table3Preset(rows=(("original", "mpc"),), targets=1, trials=1,
                        protocol=paper_protocol(0.1))
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", tiny)
    out = tmp_path / "t3"
    campaign.run_table3("quick", out, checkpoint=default_checkpoint(), workers=1, quiet=True)
    first = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(first) == 1
    # Another model file (same weights, different bytes on disk: a copy with one byte appended).
    other = tmp_path / "other.pt"
    shutil.copy(default_checkpoint(), other)
    with other.open("ab") as f:
        f.write(b"\0")
    calls: list[str] = []
    real = campaign._run_one
    monkeypatch.setattr(campaign, "_run_one", lambda job: calls.append(job[0]) or real(job))
    # (workers=1 runs in-process, so the patched _run_one is what runs)
    campaign.run_table3("quick", out, checkpoint=default_checkpoint(), workers=1, quiet=True)
    assert calls == []  # same settings: resumed, nothing rerun
    campaign.run_table3("quick", out, checkpoint=other, workers=1, quiet=True)
    assert len(calls) == 1  # another model file: run again, kept apart
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", Table3Preset(rows=tiny.rows, targets=1, trials=1,
                                                                        protocol=paper_protocol(0.15)))
    campaign.run_table3("quick", out, checkpoint=default_checkpoint(), workers=1, quiet=True)
    assert len(calls) == 2  # another time limit: run again, kept apart
    keys = [json.loads(x)["key"] for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(keys) == 3 and len(set(keys)) == 3
    assert all(k.startswith("original|mpc|t0|s0|") for k in keys)


def test_a_torn_last_journal_line_is_dropped_and_redone(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import pytest as _pytest

    from dloshape import DataError
    from dloshape.jobs import Journal

    path = tmp_path / "results.jsonl"
    path.write_text('{"key": "a", "success": true}\n{"key": "b", "succ')
    with _pytest.warns(UserWarning, match="torn last entry"):
        rows = Journal(path).load()
    assert list(rows) == ["a"]
    assert path.read_text() == '{"key": "a", "success": true}\n'
    Journal(path).append({"key": "c", "success": False})
    assert list(Journal(path).load()) == ["a", "c"]
    path.write_text('{"key": "a"\n{"key": "b", "success": true}\n')
    with _pytest.raises(DataError, match="line 1 is not a journal entry"):
        Journal(path).load()


def test_a_journal_line_that_is_not_a_trial_record_is_named(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import pytest as _pytest

    from dloshape import DataError

    with _pytest.raises(DataError, match="'x' is not a trial record"):
        TrialRecord.from_json({"key": "x", "cable": "original"}, tmp_path / "results.jsonl")


def test_wilson_intervals_hold_their_textbook_values() -> None:
    import pytest as _pytest

    from dloshape.experiments.campaign import wilson_interval

    assert wilson_interval(0, 10) == _pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == _pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(5, 10) == _pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(25, 30) == _pytest.approx((0.6644, 0.9266), abs=1e-4)
    for n in (1, 3, 30, 90):  # always a proper interval around the observed rate, narrowing with n
        for k in range(n + 1):
            low, high = wilson_interval(k, n)
            assert 0 <= low <= k / n <= high <= 1
    assert wilson_interval(15, 30)[1] - wilson_interval(15, 30)[0] > wilson_interval(45, 90)[1] - \
        wilson_interval(45, 90)[0]


@pytest.mark.slow  # a whole campaign, end to end: make test-all
def test_a_peer_style_campaign_runs_every_controller_on_the_same_trials(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import json

    from dloshape.experiments import campaign
    from dloshape.experiments.targets import select_targets
    from dloshape.pretrained import default_checkpoint
    from dloshape.sim import CABLES

    chosen = select_targets(CABLES["original"], 2, (8.0, 14.0), min_distance=0.15)
    assert len(chosen) == 2 and chosen == sorted(set(chosen))
    tiny = Table3Preset(rows=(("original", "oracle"), ("original", "jacobian")), targets=2,
                        trials=1, protocol=paper_protocol(3.0, 0.018, hold=0.5), target_motion=(8.0, 14.0),
                        min_distance=0.15)
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", tiny)
    md = campaign.run_table3("quick", tmp_path / "peer", checkpoint=default_checkpoint(), workers=1, quiet=True)
    text = md.read_text()
    rows = [json.loads(x) for x in (tmp_path / "peer" / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and {r["target"] for r in rows} == set(chosen)
    for target in chosen:  # the same start, the same target: the same start distance for every controller
        starts = {round(r["start_error_m"], 9) for r in rows if r["target"] == target}
        assert len(starts) == 1 and starts.pop() >= 0.10
    oracle_row = next(line for line in text.splitlines() if line.startswith("| original | oracle | "))
    assert oracle_row.count("(—)") == 4  # a row beyond the paper's: nothing to compare with
    assert "held 0.5 s" in text and "targets >= 15 cm from the start" in text and "## Statistics" in text
    stats = text.split("## Statistics")[1]
    assert "time to hold [s], median / p90" in stats
    for line in (x for x in stats.splitlines() if x.startswith("| original | ")):
        cells = [c.strip() for c in line.strip("|").split("|")]
        held = sorted(r["time_s"] for r in rows if r["method"] == cells[1] and r["success"])
        assert len(cells) == 8 and cells[4] == (f"{np.median(held):.2f} / {np.quantile(held, 0.9):.2f}"
                                                 if held else "—")
    assert (tmp_path / "peer" / "table3_success.png").stat().st_size > 1000
    for r in rows:  # a success held its error below e for the last 0.5 s
        assert not r["success"] or (r["time_to_threshold_s"] is not None and r["time_s"] >= r["time_to_threshold_s"]
                                    + 0.5 - 1e-9)


def test_mismatch_cables_are_the_original_with_one_property_scaled() -> None:
    import dataclasses

    import numpy as np

    from dloshape import CABLES, DualArmCableEnv
    from dloshape.experiments.presets import MISMATCH_CABLES, TABLE3_PRESETS, cable_named

    base = CABLES["original"]
    scaled = {"original_ei_x0.3": ("bend_stiffness", 0.3), "original_ei_x3": ("bend_stiffness", 3.0),
              "original_mass_x3": ("mass", 3.0), "original_length_x0.6": ("length", 0.6),
              "original_length_x1.4": ("length", 1.4)}
    assert set(MISMATCH_CABLES) == set(scaled)
    for name, (field, factor) in scaled.items():
        spec = cable_named(name)
        assert getattr(spec, field) == getattr(base, field) * factor
        same = {f.name for f in dataclasses.fields(base)} - {field, "name", "source", "bend_damping"}
        assert all(getattr(spec, f) == getattr(base, f) for f in same)
        assert spec.bend_damping / spec.bend_stiffness == base.bend_damping / base.bend_stiffness
        env = DualArmCableEnv(spec)
        obs = env.reset(seed=0, perturb=0.5)
        for _ in range(10):
            obs = env.step(np.full(12, 0.1))
        assert obs.status.ok and obs.positions.shape == (base.n_nodes, 3)
    assert {c for c, _ in TABLE3_PRESETS["mismatch"].rows} == set(MISMATCH_CABLES)
    assert TABLE3_PRESETS["mismatch-ol1e-4"].protocol.online.lr == 1e-4


@pytest.fixture(scope="module")
def settled_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """8 episodes of 4 s with a pause after every (small) waypoint: validation episodes with frames that
    settle after the first 2 s, where the paper protocol's targets come from (2 s to collect)."""
    from dloshape import CABLES
    from dloshape.data.collect import CollectConfig, collect
    from dloshape.data.motion import MotionConfig

    path = tmp_path_factory.mktemp("settled") / "original.h5"
    motion = MotionConfig(pause_probability=1.0, step_big=0.2, step_small=0.3)
    collect(CollectConfig(cable=CABLES["original"], episodes=8, duration=4.0, seed=1, motion=motion), path, workers=1,
            progress=False)
    return path


def test_the_paper_protocol_draws_settled_held_out_frames_and_starts_at_home(settled_data, tmp_path,  # type: ignore[no-untyped-def]
                                                                              monkeypatch) -> None:
    import json

    import numpy as np
    import pytest as _pytest

    from dloshape import ConfigError
    from dloshape.data.store import load_episodes
    from dloshape.data.windows import split_episodes
    from dloshape.experiments import campaign
    from dloshape.experiments.targets import dataset_targets
    from dloshape.pretrained import default_checkpoint

    targets = dataset_targets(settled_data, 2)
    assert [t.index for t in targets] == [0, 1] and dataset_targets(settled_data, 2)[1].positions.tolist() == \
        targets[1].positions.tolist()  # a pure function of the seed
    episodes = load_episodes(settled_data, ("positions", "velocities", "joint_positions"))
    _, val = split_episodes(len(episodes), 0.3, 0)
    for t in targets:  # each is a stored, settled frame of a validation episode, with its joints
        hits = [(e, f) for e in val for f in range(len(episodes[e]["positions"]))
                if np.array_equal(episodes[e]["positions"][f], t.positions.astype(np.float32))]
        assert hits
        e, f = hits[0]
        assert f >= 40  # 2 s at 20 fps: not the episode's settled start
        assert np.linalg.norm(episodes[e]["velocities"][f], axis=-1).max() < 0.01
        np.testing.assert_allclose(episodes[e]["joint_positions"][f], t.joint_positions)
    with _pytest.raises(ConfigError, match="settled frame"):
        dataset_targets(settled_data, 50)
    data = tmp_path / "data"
    data.mkdir()
    (data / "original.h5").symlink_to(settled_data)
    tiny = Table3Preset(rows=(("original", "mpc"), ("original", "oracle")), targets=2, trials=2,
                        protocol=paper_protocol(0.2), targets_from="dataset", home_start=True)
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", tiny)
    campaign.run_table3("quick", tmp_path / "p", checkpoint=default_checkpoint(), workers=1, quiet=True, data=data)
    rows = [json.loads(x) for x in (tmp_path / "p" / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 8
    for t in targets:  # every trial starts at home: one start distance per target, the target's own
        mine = [r for r in rows if r["target"] == t.index]
        assert len(mine) == 4 and len({round(r["start_error_m"], 9) for r in mine}) == 1
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "quick", Table3Preset(rows=(("shorter", "mpc"),), targets=1,
                                                                        trials=1, protocol=paper_protocol(0.2),
                                                                        targets_from="dataset"))
    with _pytest.raises(ConfigError, match="dloshape collect --cable shorter"):
        campaign.run_table3("quick", tmp_path / "q", checkpoint=default_checkpoint(), workers=1, quiet=True,
                            data=data)


def test_every_protocol_setting_is_part_of_a_trials_key(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from dloshape.control.controllers import SettleConfig
    from dloshape.experiments.campaign import TrialTask

    base = TrialTask("original", "mpc", 0, 0, "m.pt", paper_protocol(20.0))
    changed = [paper_protocol(20.0, precision="bf16"), paper_protocol(20.0, horizon=10),
               paper_protocol(20.0, hold=0.5),
               dataclasses.replace(paper_protocol(20.0), settle=SettleConfig()),
               dataclasses.replace(paper_protocol(20.0), mpc=dataclasses.replace(paper_protocol(20.0).mpc, blocks=5))]
    keys = {dataclasses.replace(base, config=c).key("sha") for c in changed}
    assert len(keys) == len(changed) and base.key("sha") not in keys  # a journal never mixes their trials
    learning = dataclasses.replace(paper_protocol(20.0), method="mpc+ol")
    faster = dataclasses.replace(base, config=paper_protocol(20.0, online_lr=1e-4, method="mpc+ol"))
    assert faster.key("sha") != dataclasses.replace(base, config=learning).key("sha")
    # the settings of a controller a trial does not run change nothing: tuning the end servo keeps
    # the oracle's trials, and the MPC's settings the end servo's
    from dloshape.control.ends import EndServoConfig

    for method, same in (("oracle", True), ("ends", False)):
        task = dataclasses.replace(base, method=method, config=dataclasses.replace(base.config, method=method))
        tuned = dataclasses.replace(task, config=dataclasses.replace(task.config, ends=EndServoConfig(gain=0.5)))
        assert (tuned.key("sha") == task.key("sha")) is same
    ends = dataclasses.replace(base, method="ends", config=dataclasses.replace(base.config, method="ends"))
    other_mpc = dataclasses.replace(changed[-1], method="ends")
    assert dataclasses.replace(ends, config=other_mpc).key("sha") == ends.key("sha")
    bf16 = dataclasses.replace(base, config=changed[0])
    checked = dataclasses.replace(base, config=paper_protocol(20.0, precision="bf16-checked"))
    checked_key = checked.key("sha")
    assert checked_key != bf16.key("sha")
    from dloshape.control import mpc

    monkeypatch.setattr(mpc.ExactCheck, "cost_error", 1e-3)  # another default bound: other trials
    assert checked.key("sha") != checked_key
    assert dataclasses.replace(TABLE3_PRESETS["peer-h10"], protocol=TABLE3_PRESETS["peer"].protocol,
                               rows=TABLE3_PRESETS["peer"].rows[:1]) == \
        dataclasses.replace(TABLE3_PRESETS["peer"], rows=TABLE3_PRESETS["peer"].rows[:1])
    assert TABLE3_PRESETS["quick-bf16"].protocol.precision == "bf16"


def test_no_campaign_drops_a_setting_of_its_preset(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Table III, Table IV and the interpolation study hand run_trial their preset's protocol whole:
    only the row's method, the DE seed of a home start and the study's interpolation differ."""
    import dataclasses

    from dloshape.control.controllers import SettleConfig
    from dloshape.control.loop import Method
    from dloshape.experiments import campaign
    from dloshape.models.base import ModelSpec

    seen: list = []

    def capture(tasks, out, workers, backend, quiet, label):  # type: ignore[no-untyped-def]
        seen.extend(tasks)
        return []

    monkeypatch.setattr(campaign, "_campaign", capture)
    protocol = dataclasses.replace(paper_protocol(7.0, 0.02, hold=0.3, latency=2, noise=0.001, horizon=7,
                                                  online_lr=3e-5, precision="bf16"), settle=SettleConfig())
    odd = Table3Preset(rows=(("real_original", "mpc+ol"),), targets=1, trials=2, protocol=protocol)
    monkeypatch.setitem(campaign.TABLE3_PRESETS, "odd", odd)
    monkeypatch.setitem(campaign.TABLE4_PRESETS, "odd", odd)

    class _Real:
        spec = ModelSpec("timeseries", "pos", 5, 7)

    monkeypatch.setattr("dloshape.models.load_model", lambda _path: _Real())
    ckpt = tmp_path / "m.pt"
    ckpt.write_bytes(b"x")
    campaign.run_table3("odd", tmp_path / "a", checkpoint=ckpt)
    campaign.run_table4("odd", tmp_path / "b", checkpoint=ckpt)
    campaign.run_interpolation_comparison("odd", tmp_path / "c", checkpoint=ckpt)
    assert {t.perception for t in seen} == {False, True} and {t.config.interpolation for t in seen} == {
        "index", "arclength"}
    for task in seen:
        assert task.config == dataclasses.replace(protocol, method=Method.parse(task.method),
                                                  interpolation=task.config.interpolation)


def test_the_table_says_what_the_oracles_score_means() -> None:
    from dloshape.experiments.campaign import _oracle_verdict

    def record(success: bool) -> TrialRecord:
        return TrialRecord("k", "original", "oracle", 0, 0, "index", success, None if success else "timeout", 0.03,
                           1.0, 20, 0.0, time_to_threshold_s=1.0 if success else None)

    assert "gripper matching" in _oracle_verdict([record(True)] * 19 + [record(False)])  # 95 %
    assert "does not suffice" in _oracle_verdict([record(True)] * 5 + [record(False)] * 5)
    assert _oracle_verdict([]) == ""


def test_the_papers_controller_stays_in_every_table_preset() -> None:
    """The default controller may change; Tables III and IV keep the paper's (H = 5, one held
    command, P 32, G 10, no stop-and-settle rule)."""
    from dloshape.control.loop import TrialConfig
    from dloshape.control.mpc import HOLD_MPC, PAPER_MPC
    from dloshape.experiments.presets import TABLE4_PRESETS

    assert (PAPER_MPC.horizon, PAPER_MPC.blocks, PAPER_MPC.moving, PAPER_MPC.de.population,
            PAPER_MPC.de.generations, PAPER_MPC.terminal_weight) == (5, 1, 5, 32, 10, 0.0)
    from dloshape.experiments.presets import DEFAULT_CONTROLLER_PRESETS

    for name, preset in {**TABLE3_PRESETS, **{f"table4-{k}": v for k, v in TABLE4_PRESETS.items()}}.items():
        mpc = preset.protocol.mpc
        if not any(method.startswith("mpc") for _, method in preset.rows):
            assert name == "peer-ends", name  # no MPC row: nothing of the MPC's to pin
            continue
        if name in DEFAULT_CONTROLLER_PRESETS:
            assert mpc == HOLD_MPC and preset.protocol.settle == TrialConfig().settle, name
            continue
        assert preset.protocol.settle is None, name
        expected = 10 if name == "peer-h10" else 5
        assert mpc == PAPER_MPC.__class__(**{**PAPER_MPC.__dict__, "horizon": expected}), name
    assert TrialConfig().mpc == HOLD_MPC and TrialConfig().settle is not None


def test_a_campaigns_target_choice_is_kept_for_its_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses
    import json

    from dloshape.experiments import campaign, targets

    calls: list[tuple[str, float]] = []

    def choose(cable, count, motion, min_distance, **_kw):  # type: ignore[no-untyped-def]
        calls.append((cable.name, min_distance))
        return [3 * k + 1 for k in range(count)]

    monkeypatch.setattr(targets, "select_targets", choose)
    far = dataclasses.replace(TABLE3_PRESETS["peer-ends"], targets=4)
    first = campaign._targets("original", far, None, tmp_path)
    assert first == [(1, {}), (4, {}), (7, {}), (10, {})] and len(calls) == 1
    assert campaign._targets("original", far, None, tmp_path) == first and len(calls) == 1  # read back
    campaign._targets("heavier", far, None, tmp_path)  # another cable, another distance: chosen anew
    campaign._targets("original", dataclasses.replace(far, min_distance=0.2), None, tmp_path)
    assert calls[1:] == [("heavier", 0.15), ("original", 0.2)]
    assert len(json.loads((tmp_path / "targets.json").read_text())) == 3
    assert campaign._targets("original", dataclasses.replace(far, min_distance=0.0), None, tmp_path) == \
        [(k, {}) for k in range(4)] and len(calls) == 3  # no distance rule: the first ones, nothing simulated
