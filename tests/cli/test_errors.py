"""Bad input to any command ends in one line, ``dloshape: error: ...`` (or argparse's usage error), status 2.

Every row runs the command line in an empty folder holding small fixture files, and checks the
promise: status 2, no traceback, the last line of stderr is the error, a fragment of the message,
and that the folder is exactly as it was (nothing written, nothing half-made). Most rows call
``main()`` in this process; the rows marked ``subprocess`` (those that set the environment MuJoCo
reads at import, and a few that check the real exit status of ``python -m dloshape.cli``) start an
interpreter. Every check here happens before any long work: no row simulates more than a reset of
the cell.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dloshape

ERROR_LINE = re.compile(r"^dloshape(?: [\w-]+)?: error: ")  # ours, or argparse's "dloshape <command>: error:"

# Fixture files (made once), linked into each row's folder. file.txt and ro/ are made per row.
CABLE_24 = "original"


def _write_fixtures(root: Path) -> None:
    import h5py
    import torch

    from dloshape.data.store import write_dataset
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.checkpoint import save_checkpoint
    from dloshape.sim import CABLES

    cable = CABLES[CABLE_24]
    n, frames = cable.n_nodes, 12
    rng = np.random.default_rng(0)
    episodes = [{"positions": 0.01 * rng.normal(size=(frames, n, 3)),
                 "velocities": 0.01 * rng.normal(size=(frames, n, 3)),
                 "commands": 0.01 * rng.normal(size=(frames, 12)), "joint_positions": np.zeros((frames, 12)),
                 "joint_velocities": np.zeros((frames, 12)), "time": np.arange(frames) / 20.0, "index": i,
                 "seed_entropy": 1, "attempt": 0} for i in range(4)]
    attrs = {"cable": cable.to_dict(), "fps": 20.0, "seed": 0, "generator": {}, "package_version": "test",
             "created": "test", "nodes": n, "frames_per_episode": frames, "dropped": {}, "episodes_requested": 4}
    write_dataset(root / "tiny.h5", attrs, iter(episodes), 4)
    write_dataset(root / "tiny10.h5", {**attrs, "fps": 10.0}, iter(episodes), 4)
    short = CABLES["less_nodes"]  # 12 nodes
    write_dataset(root / "tiny12.h5", {**attrs, "cable": short.to_dict(), "nodes": short.n_nodes},
                  iter([{**e, **{k: np.asarray(e[k])[:, :short.n_nodes] for k in ("positions", "velocities")}}
                        for e in episodes]), 4)
    for name, cable_attr in (("corrupt.h5", "{not json"), ("no_length.h5", json.dumps({"name": "x"}))):
        (root / name).write_bytes((root / "tiny.h5").read_bytes())
        with h5py.File(root / name, "a") as f:
            f.attrs["cable"] = cable_attr
    episodes[2]["positions"][5, 3] = np.nan  # a damaged file: collection never writes NaN
    write_dataset(root / "nan.h5", attrs, iter(episodes), 4)
    write_dataset(root / "none.h5", {**attrs, "episodes_requested": 1}, iter([]), 0)
    (root / "empty.pt").write_bytes(b"")
    (root / "empty.npy").write_bytes(b"")
    (root / "p.h5.parts").write_text("a file where a collection's journal folder goes\n")
    (root / "l.h5.lock").mkdir()
    (root / "m.pt.metrics.jsonl").mkdir()
    save_checkpoint(root / "tiny.pt", build_model(ModelSpec("timeseries", "pos", 2, n, hidden=8, layers=1)).eval(),
                    fps=20.0)
    save_checkpoint(root / "tiny5.pt", build_model(ModelSpec("timeseries", "pos", 2, 7, hidden=8, layers=1)).eval(),
                    fps=5.0)
    save_checkpoint(root / "tiny10.pt", build_model(ModelSpec("timeseries", "pos", 2, n, hidden=8, layers=1)).eval(),
                    fps=10.0)
    diverged = build_model(ModelSpec("timeseries", "pos", 2, n, hidden=8, layers=1)).eval()
    with torch.no_grad():
        next(diverged.parameters()).fill_(float("nan"))
    save_checkpoint(root / "nan.pt", diverged, fps=20.0)
    np.save(root / "strings.npy", np.full((n, 3), "abc"))
    np.save(root / "zeros7.npy", np.zeros((7, 3)))
    np.save(root / "world3.npy", np.eye(3))
    (root / "world.txt").write_text("1 0 0 0\n")

    def camera(t: list[float], drop: str = "") -> dict[str, object]:
        cam = {"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "R": np.eye(3).tolist(), "t": t, "width": 640,
               "height": 480}
        return {k: v for k, v in cam.items() if k != drop}

    for name, second in (("stereo.json", camera([0.1, 0, 1])), ("no_r.json", camera([0.1, 0, 1], drop="R"))):
        (root / name).write_text(json.dumps({"kind": "dloshape-stereo-calibration", "first": camera([0, 0, 1]),
                                             "second": second}))
    cell = {"ur_host": "192.0.2.1", "rb5_host": "192.0.2.2", "calibration": "stereo.json", "cameras": [0, 1],
            "control_period": 0.2}  # TEST-NET addresses: nothing answers there
    for name, entry in (("cell_ok.json", cell), ("cell_key.json", {**cell, "safety": {"max_speed": 0.3, "bogus": 1}}),
                        ("cell_fast.json", {**cell, "control_period": "fast"}),
                        ("cell_no_r.json", {**cell, "calibration": "no_r.json"})):
        (root / name).write_text(json.dumps(entry))


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cli-fixtures")
    _write_fixtures(root)
    return root


def _row(name: str, args: str | list[str], message: str, *, env: dict[str, str] | None = None,
         needs: str = "", own_process: bool = False) -> object:
    """One probe: the arguments (a string split on spaces, or a list), a fragment of the message,
    extra environment (such a row runs in a subprocess), what it needs (``readonly``: a folder the user
    cannot write; ``cv2``; ``no-ur-rtde``), and whether it runs in a subprocess (``own_process``)."""
    return pytest.param(args.split() if isinstance(args, str) else args, message, env or {}, needs,
                        bool(env) or own_process, id=name)


ROWS = [
    # 1. an empty checkpoint file, wherever a model is loaded
    _row("evaluate-empty-checkpoint", "evaluate --data tiny.h5 --checkpoint empty.pt", "empty.pt: an empty file"),
    _row("control-empty-checkpoint", "control --checkpoint empty.pt", "empty.pt: an empty file"),
    _row("stability-empty-checkpoint", "stability --checkpoint empty.pt", "empty.pt: an empty file"),
    _row("bench-mpc-empty-checkpoint", "bench mpc --checkpoint empty.pt", "empty.pt: an empty file"),
    _row("demo-empty-checkpoint", "demo --checkpoint empty.pt --out d", "empty.pt: an empty file"),
    _row("reproduce-empty-checkpoint", "reproduce online --checkpoint empty.pt --out r", "empty.pt: an empty file"),
    # options a table would ignore
    _row("reproduce-finetune-checkpoint", "reproduce finetune --checkpoint empty.pt --out r",
         "reproduce finetune does not take --checkpoint"),
    _row("reproduce-table1-cable", "reproduce table1 --cable heavier --out r",
         "reproduce table1 does not take --cable"),
    _row("reproduce-online-data", "reproduce online --data d --out r", "reproduce online does not take --data"),
    # 2. an output that cannot be written: under a file, in a read-only folder
    _row("collect-out-under-file", "collect --out file.txt/x.h5", "--out file.txt/x.h5: file.txt is a file"),
    _row("train-out-under-file", "train --data tiny.h5 --out file.txt/x.pt", "--out file.txt/x.pt: file.txt is a file"),
    _row("reproduce-out-under-file", "reproduce table1 --out file.txt/r", "--out file.txt/r: file.txt is a file"),
    _row("demo-out-under-file", "demo --out file.txt/d", "--out file.txt/d: file.txt is a file"),
    _row("demo-scripted-out-under-file", "demo --scripted --out file.txt/d", "--out file.txt/d: file.txt is a file"),
    _row("collect-out-read-only", "collect --out ro/x.h5", "--out ro/x.h5: cannot write in ro", needs="readonly"),
    _row("train-out-read-only", "train --data tiny.h5 --out ro/x.pt", "--out ro/x.pt: cannot write in ro",
         needs="readonly"),
    _row("reproduce-out-read-only", "reproduce table1 --out ro/r", "--out ro/r: cannot write in ro", needs="readonly"),
    _row("demo-out-read-only", "demo --scripted --out ro/d", "--out ro/d: cannot write in ro", needs="readonly"),
    # 3. times: inf, nan, 0, negative; episodes too short for one training window
    _row("control-time-limit-inf", "control --time-limit inf", "argument --time-limit: must be a finite number > 0"),
    _row("control-time-limit-nan", "control --time-limit nan", "argument --time-limit: must be a finite number > 0"),
    _row("control-time-limit-0", "control --time-limit 0", "argument --time-limit: must be a finite number > 0"),
    _row("control-time-limit-negative", "control --time-limit -1", "argument --time-limit: must be a finite number"),
    _row("demo-time-limit-nan", "demo --time-limit nan --out d", "argument --time-limit: must be a finite number"),
    _row("demo-time-limit-0", "demo --time-limit 0 --out d", "argument --time-limit: must be a finite number"),
    _row("collect-ray-unreachable", "collect --backend ray --address 127.0.0.1:1 --out r.h5",
         "cannot reach the Ray cluster at 127.0.0.1:1 (connection refused within 5 s)", own_process=True),
    _row("collect-address-without-ray", "collect --address 127.0.0.1:1 --out r.h5",
         "an address is for the ray backend"),
    _row("collect-duration-inf", "collect --duration inf", "argument --duration: must be a finite number > 0"),
    _row("collect-duration-nan", "collect --duration nan", "argument --duration: must be a finite number > 0"),
    _row("collect-duration-0", "collect --duration 0", "argument --duration: must be a finite number > 0"),
    _row("collect-duration-negative", "collect --duration -2", "argument --duration: must be a finite number > 0"),
    _row("collect-one-frame", "collect --duration 0.05 --episodes 1 --workers 1 --out c.h5",
         "has 1 frame(s); need at least 2"),
    _row("demo-scripted-duration-inf", "demo --scripted --duration inf --out d", "argument --duration"),
    _row("demo-scripted-duration-negative", "demo --scripted --duration -1 --out d", "argument --duration"),
    _row("demo-scripted-too-short", "demo --scripted --duration 0.1 --out d", "duration must be a finite number of "
         "seconds >= 0.2"),
    _row("train-rollout-loss-too-long", "train --data tiny.h5 --history 5 --rollout-loss 10 --out t.pt",
         "history + horizon (15) exceeds the 12 frames of an episode"),
    _row("train-rollout-loss-0", "train --data tiny.h5 --rollout-loss 0 --out t.pt",
         "argument --rollout-loss: must be an integer in 1..1000", own_process=True),
    _row("train-rollout-loss-text", "train --data tiny.h5 --rollout-loss many --out t.pt",
         "argument --rollout-loss: must be an integer in 1..1000, got 'many'"),
    _row("train-patience-0", "train --data tiny.h5 --patience 0 --out t.pt",
         "argument --patience: must be an integer >= 1"),
    _row("evaluate-nothing-to-evaluate", "evaluate --data tiny.h5", "evaluate needs --checkpoint, --baselines or both"),
    _row("evaluate-baselines-missing-data", "evaluate --data nope.h5 --baselines", "nope.h5"),
    _row("reproduce-standard-table3", "reproduce table3 --preset standard --out r", "preset must be one of"),
    # 4. seeds and devices
    _row("collect-seed-negative", "collect --seed -1 --out c.h5", "argument --seed: must be an integer in 0.."),
    _row("control-seed-negative", "control --seed -1", "argument --seed: must be an integer in 0.."),
    _row("train-seed-negative", "train --data tiny.h5 --seed -1 --out t.pt", "argument --seed: must be an integer"),
    _row("train-device-unknown", "train --data tiny.h5 --device gpu7 --out t.pt", "argument --device: invalid choice"),
    _row("evaluate-device-unknown", "evaluate --data tiny.h5 --checkpoint tiny.pt --device gpu7",
         "unknown device 'gpu7'"),
    # 5. stability
    _row("stability-bound-negative", "stability --bound -1", "argument --bound: must be a finite number in (0, 3.14"),
    _row("stability-bound-nan", "stability --bound nan", "argument --bound: must be a finite number in (0, 3.14"),
    _row("stability-targets-0", "stability --targets 0", "argument --targets: must be an integer in 1..10"),
    # 6. calibration
    _row("calibrate-square-0", "calibrate --first a/* --second b/* --square 0 --out c.json",
         "argument --square: must be a finite number in (0, 1]"),
    _row("calibrate-board-0x0", "calibrate --first a/* --second b/* --square 0.02 --board 0x0 --out c.json",
         "at least 2x2 inner corners", needs="cv2"),
    _row("calibrate-world-missing", "calibrate --first a/* --second b/* --square 0.02 --world-from-board w.npy "
         "--out c.json", "--world-from-board w.npy: no such file", needs="cv2"),
    _row("calibrate-world-not-npy", "calibrate --first a/* --second b/* --square 0.02 --world-from-board world.txt "
         "--out c.json", "--world-from-board world.txt: not a .npy file", needs="cv2"),
    _row("calibrate-world-shape", "calibrate --first a/* --second b/* --square 0.02 --world-from-board world3.npy "
         "--out c.json", "world3.npy: world_from_board must be a 4x4 matrix, got shape (3, 3)", needs="cv2"),
    # 7. benchmarks and the scripted demo
    _row("bench-sim-steps-negative", "bench sim --steps -5", "argument --steps: must be an integer >= 1"),
    _row("bench-model-repeats-0", "bench model --repeats 0", "argument --repeats: must be an integer >= 1"),
    _row("bench-decisions-states-0", "bench decisions --states 0", "argument --states: must be an integer >= 1"),
    _row("bench-sim-states", "bench sim --states 4", "--states: only with bench decisions"),
    _row("bench-train-missing-data", "bench train --data nothing.h5", "nothing.h5: no such file"),
    _row("bench-train-epochs-0", "bench train --epochs 0", "argument --epochs: must be an integer >= 1"),
    _row("bench-train-data-and-episodes", "bench train --data tiny.h5 --episodes 5",
         "bench train: --episodes counts the episodes it collects; with --data it collects none"),
    _row("bench-train-checkpoint", "bench train --checkpoint tiny.pt",
         "bench train: no --checkpoint; it trains the bundled model's architecture from scratch"),
    _row("bench-sim-data", "bench sim --data tiny.h5", "--data: only with bench train"),
    _row("bench-model-epochs", "bench model --epochs 2", "--epochs: only with bench train"),
    _row("bench-allow-busy-without-results", "bench sim --allow-busy", "--allow-busy: only with --results"),
    _row("demo-scripted-duration-0", "demo --scripted --duration 0 --out d", "argument --duration: must be a finite"),
    # 8. the real cell's file
    _row("real-unknown-safety-key", "control --real cell_key.json --cable real_original --checkpoint tiny5.pt",
         "cell_key.json: unknown safety setting(s) 'bogus'"),
    _row("real-control-period-string", "control --real cell_fast.json --cable real_original --checkpoint tiny5.pt",
         "cell_fast.json: control_period must be a finite number, got 'fast'"),
    _row("real-calibration-without-r", "control --real cell_no_r.json --cable real_original --checkpoint tiny5.pt",
         "no_r.json: the 'second' camera lacks 'R'"),
    _row("real-robot-unreachable", "control --real cell_ok.json --cable real_original --checkpoint tiny5.pt "
         "--target zeros7.npy", "rtde_control", needs="no-ur-rtde"),
    # 9. corrupt files
    _row("info-corrupt-cable", "info corrupt.h5", "corrupt.h5: corrupt dataset attribute 'cable' (not JSON",
         own_process=True),
    _row("info-cable-without-fields", "info no_length.h5", "no_length.h5: corrupt dataset attribute 'cable'"),
    _row("train-corrupt-cable", "train --data corrupt.h5 --out t.pt", "corrupt dataset attribute 'cable'"),
    _row("evaluate-corrupt-cable", "evaluate --data corrupt.h5 --checkpoint tiny.pt",
         "corrupt dataset attribute 'cable'"),
    _row("control-target-strings", "control --target strings.npy", "strings.npy: the target must hold real numbers"),
    # 10. a MUJOCO_GL that MuJoCo does not know, for commands that render
    _row("demo-bad-mujoco-gl", "demo --scripted --duration 0.5 --out d", "MUJOCO_GL='nonsense' is not an OpenGL",
         env={"MUJOCO_GL": "nonsense"}),
    _row("control-video-bad-mujoco-gl", "control --video v.mp4", "MUJOCO_GL='nonsense' is not an OpenGL",
         env={"MUJOCO_GL": "nonsense"}),
    _row("control-video-empty-mujoco-gl", "control --video v.mp4", "MUJOCO_GL='' renders through GLFW, which needs a "
         "display", env={"MUJOCO_GL": "", "DISPLAY": ""}),
    _row("control-video-glfw-mujoco-gl", "control --video v.mp4", "MUJOCO_GL='glfw' renders through GLFW",
         env={"MUJOCO_GL": "glfw", "DISPLAY": ""}),
    _row("demo-mujoco-gl-off", "demo --scripted --duration 0.5 --out d", "MUJOCO_GL='off' turns MuJoCo's rendering off",
         env={"MUJOCO_GL": "off"}),
    # 11. unbounded sizes and counts
    _row("control-horizon-huge", "control --horizon 100000", "argument --horizon: must be an integer in 1..100"),
    _row("model-info-nodes-huge", "model-info --nodes 1000000", "argument --nodes: must be an integer in 2..1000"),
    _row("reproduce-workers-0", "reproduce table1 --workers 0 --out r", "argument --workers: must be an integer in 1"),
    _row("collect-workers-0", "collect --workers 0 --out c.h5", "argument --workers: must be an integer in 1"),
    _row("collect-episodes-0", "collect --episodes 0 --out c.h5", "argument --episodes: must be an integer >= 1"),
    # 12. outputs that would only fail after the trial
    _row("control-plot-extension", "control --plot p.xyz", "--plot p.xyz: plot path must end in one of"),
    _row("control-plot-read-only", "control --plot ro/p.png", "--plot ro/p.png: cannot write in ro", needs="readonly"),
    _row("control-video-extension", "control --video v.txt", "--video v.txt: video path must end in .mp4 or .gif"),
    # 13. an empty value is a mistake, not "not given" (collect --out '' wrote data/original.h5)
    _row("collect-out-empty", ["collect", "--out", ""], "argument --out: must not be empty", own_process=True),
    _row("control-checkpoint-empty", ["control", "--checkpoint", ""], "argument --checkpoint: must not be empty"),
    _row("control-plot-empty", ["control", "--plot", ""], "argument --plot: must not be empty"),
    _row("control-video-empty", ["control", "--video", ""], "argument --video: must not be empty"),
    # 14. a seed HDF5 cannot store (it failed only at the final write, on every rerun)
    _row("collect-seed-huge", "collect --seed 99999999999999999999999 --out c.h5",
         "argument --seed: must be an integer in 0..9223372036854775807"),
    _row("collect-seed-2-64", f"collect --seed {2**64} --out c.h5", "argument --seed: must be an integer in 0.."),
    # 15. NaN is never a result: NaN data, a model with NaN weights (evaluate reported NaN, exit 0)
    _row("evaluate-nan-data", "evaluate --data nan.h5 --checkpoint tiny.pt --json",
         "nan.h5: episode 000002 holds NaN or inf in 'positions'"),
    _row("evaluate-nan-weights", "evaluate --data tiny.h5 --checkpoint nan.pt --json",
         "nan.pt: the checkpoint's weights hold NaN or inf"),
    _row("info-nan-data", "info nan.h5 --json", "nan.h5: episode 000002 holds NaN or inf in 'positions'"),
    _row("train-nan-data", "train --data nan.h5 --epochs 1 --out t.pt",
         "nan.h5: episode 000002 holds NaN or inf in 'positions'"),
    _row("control-nan-weights", "control --checkpoint nan.pt", "nan.pt: the checkpoint's weights hold NaN or inf"),
    _row("stability-nan-weights", "stability --checkpoint nan.pt",
         "nan.pt: the checkpoint's weights hold NaN or inf"),
    _row("info-no-episodes", "info none.h5", "none.h5: holds no episodes"),
    _row("info-no-episodes-json", "info none.h5 --json", "none.h5: holds no episodes"),
    _row("train-no-episodes", "train --data none.h5 --out t.pt", "none.h5: holds no episodes"),
    _row("control-target-empty-npy", "control --target empty.npy", "empty.npy: cannot read the target"),
    # A collection where every attempt diverges (it exited 0 with a 0-episode file and left MUJOCO_LOG.TXT
    # here); it simulates the few steps each attempt lasts.
    _row("collect-every-attempt-diverges",
         "collect --mass 1e9 --episodes 1 --duration 0.5 --workers 1 --quiet --out d.h5",
         "every attempt of all 1 episode(s) was dropped", own_process=True),
    # outputs' sidecars of the wrong kind
    _row("collect-parts-is-a-file", "collect --episodes 1 --out p.h5", "p.h5.parts: exists and is not a folder"),
    _row("collect-lock-is-a-folder", "collect --episodes 1 --out l.h5", "l.h5.lock: a folder where l.h5's lock file"),
    _row("train-metrics-is-a-folder", "train --data tiny.h5 --out m.pt",
         "m.pt.metrics.jsonl: a folder where the training's metrics file goes"),
    # cables too small or light for MuJoCo's numerical limits (MuJoCo's compiler errors, as tracebacks)
    _row("collect-cable-tiny", "collect --length 0.000001 --diameter 0.0000001 --episodes 1 --out c.h5",
         "cannot be simulated: fromto points too close in geom"),
    _row("control-cable-tiny", "control --length 0.000001 --diameter 0.0000001",
         "cannot be simulated: fromto points too close in geom"),
    _row("stability-cable-tiny", "stability --length 0.000001 --diameter 0.0000001",
         "cannot be simulated: fromto points too close in geom"),
    _row("collect-cable-weightless", "collect --mass 1e-12 --episodes 1 --out c.h5",
         "(length 0.5 m, diameter 0.0435 m, mass 1e-12 kg, 12 segments) cannot be simulated: mass and inertia"),
    # memory that cannot exist, estimated before any work (an episode of 10^6 s: 2 * 10^7 frames)
    _row("collect-duration-huge", "collect --duration 1000000 --episodes 1 --workers 8 --out c.h5",
         "an episode of 1e+06 s (20000000 frames) on each of 8 worker(s) would need about"),
    # 16. a model paired with data of another rate (scored without a word)
    _row("evaluate-other-fps", "evaluate --data tiny.h5 --checkpoint tiny10.pt",
         "tiny10.pt: the model was trained at 10 fps, the data runs at 20 fps"),
    _row("train-init-other-fps", "train --data tiny.h5 --init tiny10.pt --history 2 --epochs 1 --out t.pt",
         "--init tiny10.pt: the model was trained at 10 fps, the data runs at 20 fps"),
    # ... and a model paired with a benchmark's or the demo's cell (check_pairing, as control does)
    _row("bench-mpc-other-fps", "bench mpc --checkpoint tiny10.pt",
         "tiny10.pt: the model was trained at 10 fps, bench mpc's cell (the original cable) runs at 20 fps"),
    _row("bench-mpc-other-nodes", "bench mpc --checkpoint tiny5.pt",
         "tiny5.pt: the model is for 7 nodes, bench mpc's cell (the original cable) has 24"),
    _row("bench-decisions-other-nodes", "bench decisions --checkpoint tiny5.pt",
         "tiny5.pt: the model is for 7 nodes, bench decisions' data (the original cable) has 24"),
    _row("bench-train-other-fps", "bench train --data tiny10.h5",
         "bench train (the bundled model's architecture): the model was trained at 20 fps, tiny10.h5 runs at 10 fps"),
    _row("bench-train-other-nodes", "bench train --data tiny12.h5",
         "bench train (the bundled model's architecture): the model is for 24 nodes, tiny12.h5 has 12"),
    _row("demo-other-nodes", "demo --method mpc --checkpoint tiny5.pt --out d",
         "tiny5.pt: the model is for 7 nodes, the demo's cable has 24 (the demo has no interpolation"),
    # ROS 2 bags (issue 28): the dataset, the episodes and the outputs are checked before a bag is written
    _row("export-missing-data", "export nothing.h5 --rosbag bags", "nothing.h5: no such file"),
    _row("export-episode-out-of-range", "export tiny.h5 --rosbag bags --episodes 9",
         "--episodes 9: tiny.h5 has episodes 0..3"),
    _row("export-rosbag-is-a-file", "export tiny.h5 --rosbag file.txt",
         "--rosbag file.txt: exists and is not a folder"),
    _row("export-episode-negative", "export tiny.h5 --rosbag bags --episodes -1",
         "argument --episodes: must be an integer >= 0"),
    _row("import-not-a-bag", "import tiny.h5 --out b.h5", "tiny.h5: not a ROS 2 bag"),
    _row("import-missing-bag", "import nothere --out b.h5", "nothere: no such bag"),
    _row("import-out-not-h5", "import ro --out b.txt", "--out b.txt: a dataset file ends in .h5"),
    _row("import-out-exists", "import ro --out tiny.h5", "--out tiny.h5: exists; pass --overwrite"),
    _row("import-fps-0", "import ro --fps 0 --out b.h5", "argument --fps: must be a finite number > 0"),
    _row("import-unknown-cable", "import ro --cable nonesuch --out b.h5", "unknown cable 'nonesuch'"),
    # Rerun recordings (issue 28): the name, the folder and the episode are checked before any work
    _row("control-rerun-not-rrd", "control --rerun trial.mp4",
         "--rerun trial.mp4: a Rerun recording's name ends in .rrd"),
    _row("control-rerun-under-file", "control --rerun file.txt/t.rrd", "--rerun file.txt/t.rrd: file.txt is a file"),
    _row("view-without-output", "view tiny.h5", "view needs --rerun FILE.rrd or --rerun-spawn"),
    _row("view-episode-out-of-range", "view tiny.h5 --episode 4 --rerun e.rrd",
         "--episode 4: tiny.h5 has episodes 0..3"),
    _row("view-missing-data", "view nothing.h5 --rerun e.rrd", "nothing.h5: no such file"),
    _row("view-episode-negative", "view tiny.h5 --episode -1 --rerun e.rrd", "argument --episode: must be an integer"),
]


def _env(extra: dict[str, str]) -> dict[str, str]:
    """This process's environment, with the dloshape it imported first on PYTHONPATH."""
    env = dict(os.environ)
    source = str(Path(dloshape.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (source, env.get("PYTHONPATH", "")) if p)
    env.update(extra)
    return env


def _writable(folder: Path) -> bool:
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dloshape.cli", *args], cwd=cwd, env=_env(env), capture_output=True,
                          text=True, timeout=120)


def _main(args: list[str], cwd: Path, monkeypatch: pytest.MonkeyPatch,
          capsys: pytest.CaptureFixture[str]) -> subprocess.CompletedProcess[str]:
    """``main(args)`` in this process, in ``cwd``: its exit status (argparse's SystemExit too) and output."""
    from dloshape.cli import main

    capsys.readouterr()  # what earlier code printed is not this row's
    with monkeypatch.context() as scoped:
        scoped.chdir(cwd)
        try:
            status = main(args)
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, status, out, err)


@pytest.mark.parametrize(("args", "message", "env", "needs", "in_subprocess"), ROWS)
def test_bad_input_is_one_line_before_any_work(args: list[str], message: str, env: dict[str, str], needs: str,
                                               in_subprocess: bool, fixtures: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    if needs == "cv2":
        pytest.importorskip("cv2", reason="the perception extra is not installed")
    if needs == "no-ur-rtde" and importlib.util.find_spec("rtde_control") is not None:
        pytest.skip("ur_rtde is installed: the driver would really try to reach the robot")
    for item in fixtures.iterdir():
        (tmp_path / item.name).symlink_to(item)
    (tmp_path / "file.txt").write_text("a file, not a folder\n")
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    try:
        if needs == "readonly":
            try:
                (tmp_path / "ro" / "probe").touch()
            except OSError:
                pass
            else:  # root writes through permission bits: take a folder of a read-only file system instead
                (tmp_path / "ro" / "probe").unlink()
                (tmp_path / "ro").rmdir()
                unwritable = next((d for d in ("/sys", "/proc/self") if not _writable(Path(d))), None)
                if unwritable is None:
                    pytest.skip("no folder here refuses this user's writes")
                (tmp_path / "ro").symlink_to(unwritable)
        before = _snapshot(tmp_path)
        result = _run(args, tmp_path, env) if in_subprocess else _main(args, tmp_path, monkeypatch, capsys)
        after = _snapshot(tmp_path)
    finally:
        if not (tmp_path / "ro").is_symlink():
            (tmp_path / "ro").chmod(0o755)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert lines and ERROR_LINE.match(lines[-1]), result.stderr
    if lines[-1].startswith("dloshape: error: "):
        assert len(lines) == 1, result.stderr  # ours: exactly one line
    assert message in lines[-1], lines[-1]
    assert after == before, "the failed command changed its folder"


def test_a_bad_mujoco_gl_leaves_commands_that_do_not_render_working(tmp_path: Path) -> None:
    result = _run(["cables", "--json", "--no-pluck"], tmp_path, {"MUJOCO_GL": "nonsense"})
    assert result.returncode == 0, result.stderr
    assert "original" in json.loads(result.stdout)


def test_a_known_gl_backend_without_its_library_breaks_only_rendering(tmp_path: Path) -> None:
    # Issue 14: MUJOCO_GL=osmesa without libOSMesa made `import mujoco` fail, so every command died.
    env = _env({"MUJOCO_GL": "osmesa"})
    env.pop("PYOPENGL_PLATFORM", None)  # as a user's shell has it (this process's MuJoCo set it for EGL)

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "dloshape.cli", *args], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=120)

    assert run("cables", "--no-pluck").returncode == 0  # nothing to render: it works
    rendered = run("demo", "--scripted", "--duration", "0.2", "--no-video", "--out", "d")
    if rendered.returncode == 0:
        pytest.skip("OSMesa is installed here: the backend works")
    lines = [line for line in rendered.stderr.splitlines() if line.strip()]
    assert rendered.returncode == 2 and "Traceback" not in rendered.stderr, rendered.stderr
    # Whether `import mujoco` or the context fails depends on the PyOpenGL build; either way one line
    # that names the backend's library.
    assert len(lines) == 1 and "osmesa" in lines[0] and "install" in lines[0] and "libosmesa6" in lines[0], lines


def test_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """``dloshape cables --json --no-pluck | head -c 20``: no BrokenPipeError traceback, the SIGPIPE status."""
    proc = subprocess.Popen([sys.executable, "-m", "dloshape.cli", "cables", "--json", "--no-pluck"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path, env=_env({}))
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away before the writer is done (it is still importing)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipeError" not in err


def test_a_model_too_large_for_the_memory_is_refused_before_it_is_built(tmp_path: Path) -> None:
    """Issue 29: ``model-info --hidden 4096 --layers 32 --history 100`` under a memory cap was killed or a
    MemoryError; its size is estimated first (on PyTorch's meta device) and refused in one line."""
    resource = pytest.importorskip("resource")
    cap = 6 * 2**30  # room for Python and PyTorch, not for 47 GiB of weights

    def capped() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    args = [sys.executable, "-m", "dloshape.cli", "model-info", "--hidden", "4096", "--layers", "32", "--history",
            "100"]
    result = subprocess.run(args, cwd=tmp_path, env=_env({}), capture_output=True, text=True, timeout=120,
                            preexec_fn=capped)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    expected = "dloshape: error: the timeseries model (12680 M parameters) would need about 47.2 GiB"
    assert lines[0].startswith(expected), lines[0]
    small = subprocess.run(args[:4], cwd=tmp_path, env=_env({}), capture_output=True, text=True, timeout=120,
                           preexec_fn=capped)
    assert small.returncode == 0, small.stderr  # the cap leaves room for an ordinary model


def test_a_path_the_terminal_cannot_encode_is_escaped(fixtures: Path, tmp_path: Path) -> None:
    """Issue 29: ``PYTHONIOENCODING=ascii dloshape info`` on a non-ASCII path ended in UnicodeEncodeError."""
    (tmp_path / "données.h5").symlink_to(fixtures / "tiny.h5")
    result = _run(["info", "données.h5"], tmp_path, {"PYTHONIOENCODING": "ascii"})
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    assert result.stdout.startswith("donn\\xe9es.h5: dloshape dataset"), result.stdout
