"""``dloshape demo``: the project's main job on built-in defaults.

The default controller (the end servo, ``dloshape.control.ends``; ``--method mpc`` or ``mpc+ol``: the
bundled pretrained model's MPC, with online learning) drives the original cable from start
configuration 0 to the bundled target shape, printing progress; a Fig. 5-style picture and a
video of the trial go to ``./dloshape-demo/``. ``--scripted`` instead runs a scripted motion of
both arms (no model), which needs nothing but the simulator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DEMO_METHOD", "DEMO_METHODS", "DEMO_TIME_LIMIT", "run_control_demo", "run_demo"]

# The bundled model is of the demo cable's own 24 nodes: no interpolation.
DEMO_METHODS = ("ends", "mpc", "mpc+ol")
DEMO_METHOD = "ends"  # the default controller (control.loop.DEFAULT_METHOD)
DEMO_TIME_LIMIT = 30.0  # seconds of simulated time


def run_control_demo(out: str | Path = "dloshape-demo", method: str = DEMO_METHOD,
                     time_limit: float = DEMO_TIME_LIMIT, video: bool = True,
                     checkpoint: str | Path | None = None, log: Any = print) -> dict[str, Any]:
    """Closed-loop shape control on the original cable; returns a summary.

    Every setting, the model and the renderer are checked before ``out`` is made.
    """
    from dloshape.control.loop import MODEL_FREE, default_trial
    from dloshape.experiments.harness import TrialOutputs, run_shape_trial
    from dloshape.models import load_model
    from dloshape.models.checkpoint import check_pairing, model_fps
    from dloshape.models.fast import default_threads
    from dloshape.pretrained import default_checkpoint, demo_target
    from dloshape.sim import CABLES
    from dloshape.sim.render import check_gl_backend

    config = default_trial(method, time_limit=time_limit, fast_threads=default_threads())
    model = load_model(checkpoint or default_checkpoint())
    cable = CABLES["original"]
    if config.method.controller not in MODEL_FREE:  # as `control`: the end servo never calls the model
        # (its rate needs no check: the simulated cell runs at the model's)
        check_pairing(str(checkpoint or default_checkpoint()), model.spec, model_fps(model),
                      against="the demo's cable", nodes=cable.n_nodes,
                      nodes_hint=f"the demo has no interpolation: give a model of {cable.n_nodes} nodes, or run "
                                 f"dloshape control --method {method}+i")
    if video:
        check_gl_backend()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    target = np.load(demo_target())
    outputs = TrialOutputs(video=out / "control.mp4" if video else None, plot=out / "control.png", progress_every=0.5)
    log(f"dloshape demo: {method} drives the original cable to the bundled target (tolerance "
        f"{100 * config.tolerance:g} cm, limit {time_limit:g} s)")
    run = run_shape_trial(model, cable, target, config, start=0, outputs=outputs, log=log)
    summary = run.summary()
    summary["start_error_m"] = run.result.errors[0]
    summary["picture"] = summary.pop("plot")
    return summary


def run_demo(out: str | Path = "dloshape-demo", duration: float = 6.0, cable: str = "original",
             width: int = 640, height: int = 480, video: bool = True) -> dict[str, Any]:
    """Scripted motion of the cell, rendered; returns a summary (also printed by the CLI).

    ``duration`` must hold at least 4 control periods (the picture shows 4 moments); it and the
    renderer are checked before ``out`` is made.
    """
    import math

    from PIL import Image

    from dloshape.errors import ConfigError
    from dloshape.sim import DualArmCableEnv
    from dloshape.sim.render import CellRenderer, check_gl_backend, write_video
    from dloshape.sim.scripted import GripperPathFollower, wave_path

    env = DualArmCableEnv(cable, seed=0)
    period = env.config.control_period
    if not (math.isfinite(duration) and round(duration / period) >= 4):
        raise ConfigError(f"duration must be a finite number of seconds >= {4 * period:g} (4 control periods of "
                          f"{period:g} s: the picture shows 4 moments), got {duration}")
    check_gl_backend()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    obs = env.reset()
    follower = GripperPathFollower(env, wave_path(amplitude=0.08, frequency=0.4, spread=-0.1))
    frames, keyframes = [], []
    steps = round(duration / period)
    max_gap = 0.0
    failures: set[str] = set()
    with CellRenderer(env.model, width, height) as renderer:
        for k in range(steps):
            obs = env.step(follower.command())
            max_gap = max(max_gap, obs.end_gap)
            failures.update(obs.status.failures)
            if video or k % (steps // 4) == 0:
                frame = renderer.render(env.data, "front")
                frames.append(frame)
                if k % (steps // 4) == 0:
                    keyframes.append(frame)
        keyframes.append(renderer.render(env.data, "front"))
    picture = out / "scripted_motion.png"
    grid = np.vstack([np.hstack(keyframes[0:2]), np.hstack(keyframes[2:4])])
    Image.fromarray(grid).save(picture)
    result: dict[str, Any] = {"picture": str(picture), "steps": steps, "simulated_s": steps * env.config.control_period,
                              "max_end_gap_mm": 1000 * max_gap, "failures": sorted(failures)}
    if video:
        result["video"] = str(write_video(frames, out / "scripted_motion.mp4", fps=1 / env.config.control_period))
    return result
