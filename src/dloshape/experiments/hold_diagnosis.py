"""Why a controller settles off target: the model against the cell where the trial ended.

For each target, the controller (a hold-study candidate, default ``move-stop+settle``) runs for T
seconds with a tolerance no trial meets, so that it runs on to where it settles. The arms then
stop and the cable settles (at least 1.5 s, then until it moves slower than 2 mm/s, at most 10 s),
and there, with the cell saved and restored between
what-ifs (:meth:`~dloshape.sim.env.DualArmCableEnv.save_state`), it measures:

- the settled error, and the error the model predicts for the plan that keeps the arms stopped;
- the drift of the shape over that plan's horizon: the cell's, and the model's prediction of it;
- how far the joints are from the target's recorded joints (largest |dq|, rad), against how close
  the shapes are: where a small shape error needs a large joint motion, the shape is nearly blind
  to that motion;
- the sensitivity of the settled shape to each joint (a command for the plan's moving steps, then
  stopped; central differences of 0.05 epsilon), the model's against the cell's: relative error
  and cosine per joint.

Each target is a journal line (an interrupted run resumes); ``diagnosis.md`` is the table.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.experiments.hold_study import BUNDLED, model_key, model_name, row_label
from dloshape.jobs import Journal, run_journaled

__all__ = ["diagnose_target", "run_hold_diagnosis"]

SETTLE_STEPS = 30  # at least 1.5 s with the arms stopped before measuring (the swing rings for about 1 s),
SETTLE_SPEED = 0.002  # then on until the cable moves slower than this (m/s, RMS over the nodes),
MAX_SETTLE_STEPS = 200  # or 10 s
EXTRA_SETTLE = 20  # steps the cell settles after each what-if plan before its shape is taken


def diagnose_target(candidate: str, cable_name: str, targets: str, target: int, time_limit: float,
                    checkpoint: str, model_label: str = BUNDLED) -> dict[str, Any]:
    """Run ``candidate`` on one target of the hold study and measure the model against the cell
    where it settled (see the module's docstring)."""
    from dloshape.control.cost import shape_rmse
    from dloshape.control.judge import node_speed
    from dloshape.control.loop import run_trial
    from dloshape.control.mpc import MPC
    from dloshape.core import N_JOINTS, end_node_span
    from dloshape.experiments.harness import model_fps, trial_cell
    from dloshape.experiments.hold_study import CANDIDATES
    from dloshape.experiments.presets import cable_named
    from dloshape.experiments.targets import make_target, rigid_target
    from dloshape.models import load_model
    from dloshape.models.fast import make_fast
    from dloshape.runtime import torch_threads

    cable = cable_named(cable_name)
    made = make_target(cable, target, motion_seconds=(8.0, 14.0)) if targets == "peer" else rigid_target(cable, target)
    config = dataclasses.replace(CANDIDATES[candidate], time_limit=time_limit, tolerance=1e-4, hold=0.0)
    goal = made.positions
    with torch_threads(1):
        model = load_model(checkpoint)
        if model.spec.nodes != cable.n_nodes:
            from dloshape.errors import ConfigError

            raise ConfigError(f"the diagnosis compares the model's nodes with the cell's: the {cable_name!r} cable has "
                              f"{cable.n_nodes} nodes and the model {model.spec.nodes}")
        env, cell, first = trial_cell(cable, model_fps(model), 0)
        result = run_trial(cell, model, goal, config, start=first, target_joints=made.joint_positions)
        history: list[np.ndarray] = []
        while len(history) < MAX_SETTLE_STEPS:
            obs = env.step(np.zeros(N_JOINTS))
            history.append(obs.positions)
            if len(history) >= SETTLE_STEPS and node_speed(obs.velocities) < SETTLE_SPEED:
                break
        plan = config.mpc
        m = model.spec.history
        predictor = make_fast(model, threads=1, precision="fp32")
        mpc = MPC(predictor, m, goal, plan.stretch_ratio * end_node_span(cable), plan)
        states, past = np.stack(history[-m:]), np.zeros((m - 1, N_JOINTS))

        def model_settled(commands: np.ndarray) -> np.ndarray:  # (P, 12) -> (P, N, 3), the plan's last shape
            return mpc.trajectories(states, past, commands)[:, -1, :, :3]

        def cell_after(command: np.ndarray, steps: int) -> np.ndarray:
            """The cell's shape ``steps`` steps into the plan of ``command`` (then put back)."""
            saved = env.save_state()
            for k in range(steps):
                positions = env.step(command if k < plan.moving else np.zeros(N_JOINTS)).positions
            env.restore_state(saved)
            return positions

        def cell_settled(command: np.ndarray) -> np.ndarray:  # the plan, and EXTRA_SETTLE steps more at rest
            return cell_after(command, plan.horizon + EXTRA_SETTLE)

        now = history[-1]
        still_model = model_settled(np.zeros((1, N_JOINTS)))[0]
        still_cell = cell_after(np.zeros(N_JOINTS), plan.horizon)  # over the same horizon as the model's
        delta = 0.05 * plan.command_bound
        probes = np.concatenate([np.eye(N_JOINTS), -np.eye(N_JOINTS)]) * delta
        predicted = model_settled(probes)
        j_model = ((predicted[:N_JOINTS] - predicted[N_JOINTS:]).reshape(N_JOINTS, -1) / (2 * delta)).T
        j_cell = np.stack([(cell_settled(p) - cell_settled(-p)).ravel() / (2 * delta) for p in probes[:N_JOINTS]], 1)
    cosine = (j_model * j_cell).sum(0) / (np.linalg.norm(j_model, axis=0) * np.linalg.norm(j_cell, axis=0))
    return {"key": _key(candidate, cable_name, targets, target, time_limit, model_label),
            "candidate": candidate, "model": model_label,
            "cable": cable_name, "targets": targets, "target": target, "trial_min_error_m": float(min(result.errors)),
            "settle_s": len(history) * env.control_period,
            "settled_error_m": float(shape_rmse(now, goal)),
            "model_stopped_error_m": float(shape_rmse(still_model, goal)),
            "cell_drift_m": float(shape_rmse(still_cell, now)), "model_drift_m": float(shape_rmse(still_model, now)),
            "joint_distance_rad": float(np.abs(made.joint_positions - env.joint_positions()).max()),
            "jacobian_error": float(np.linalg.norm(j_model - j_cell) / np.linalg.norm(j_cell)),
            "cosine_min": float(cosine.min()), "cosine_median": float(np.median(cosine))}


def _key(candidate: str, cable: str, targets: str, target: int, time_limit: float, model: str) -> str:
    return f"{candidate}|{cable}|{targets}|t{target}|T{time_limit:g}{model_key(model)}"


def _run(job: tuple[str, str, str, int, float, str, str]) -> dict[str, Any]:
    return diagnose_target(*job)


def run_hold_diagnosis(out: str | Path, candidate: str = "move-stop+settle", cable: str = "original",
                       targets: str = "peer", indices: list[int] | None = None, time_limit: float = 15.0,
                       checkpoint: str | None = None, workers: int = 2, model: str | None = None) -> Path:
    """Diagnose ``indices`` (default: the hold study's first 10 targets), resuming ``out``'s journal;
    writes ``diagnosis.md``. ``checkpoint`` (default: the bundled model) and its name ``model``."""
    from dloshape.experiments.presets import TABLE3_PRESETS, cable_named
    from dloshape.experiments.targets import select_targets

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, label = model_name(checkpoint, model)
    if indices is None:
        p = TABLE3_PRESETS["peer"]
        indices = (select_targets(cable_named(cable), 10, p.target_motion, p.min_distance) if targets == "peer"
                   else list(range(10)))
    journal = Journal(out / "diagnosis.jsonl")
    done = journal.load()
    jobs = [(candidate, cable, targets, t, time_limit, ckpt, label) for t in indices
            if _key(candidate, cable, targets, t, time_limit, label) not in done]
    run_journaled(_run, jobs, journal, done, workers=workers, desc="hold diagnosis", unit="target")
    md = out / "diagnosis.md"
    md.write_text(diagnosis_markdown(list(done.values())))
    return md


def diagnosis_markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| candidate | targets | target | lowest error in the trial [cm] | settled error [cm] | model's, arms "
             "stopped [cm] | drift, cell / model [cm] | max joint distance to the target's [rad] | model J vs "
             "cell J: relative error, cosine min / median |", "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (row_label(r), r["targets"], r["target"])):
        lines.append(f"| {row_label(r)} | {r['targets']} | {r['target']} | {100 * r['trial_min_error_m']:.2f} | "
                     f"{100 * r['settled_error_m']:.2f} | {100 * r['model_stopped_error_m']:.2f} | "
                     f"{100 * r['cell_drift_m']:.2f} / {100 * r['model_drift_m']:.2f} | "
                     f"{r['joint_distance_rad']:.2f} | {r['jacobian_error']:.2f}, "
                     f"{r['cosine_min']:.2f} / {r['cosine_median']:.2f} |")
    for label in sorted({row_label(r) for r in rows}):
        mine = [r for r in rows if row_label(r) == label]
        med = {k: float(np.median([r[k] for r in mine])) for k in ("settled_error_m", "cell_drift_m", "model_drift_m",
                                                                     "jacobian_error", "joint_distance_rad")}
        lines.append(f"\n{label}, medians over {len(mine)} targets: settled error {100 * med['settled_error_m']:.2f} "
                     f"cm; drift with the arms stopped, cell {100 * med['cell_drift_m']:.2f} cm against the model's "
                     f"{100 * med['model_drift_m']:.2f} cm; the model's J off the cell's by "
                     f"{100 * med['jacobian_error']:.0f} %; joints {med['joint_distance_rad']:.2f} rad from "
                     "the target's.")
    return "\n".join(lines) + "\n"


_PAGE = """# Why the default settles off target: the model against the cell

For each target the controller runs on (tolerance 1e-4, so that no trial ends early) to where it
settles. The arms then stop, the cable settles (at least 1.5 s, then until it moves slower than
2 mm/s), and there, with the cell saved and restored between what-ifs, the study measures the
settled error; the error the model predicts for the plan that keeps the arms stopped; the drift of
the shape over that plan's 0.8 s, the cell's against the model's prediction; the largest distance of
a joint from the target's recorded joints; and the settled shape's sensitivity to each joint (a
command for the plan's 4 moving steps, then stopped; central differences of 0.05 epsilon), the
model's against the cell's: relative error of the whole matrix, and the cosine per joint.

"""


def _command() -> str:
    """This run's command line as a user types it, without the note's text."""
    import sys

    argv, out, skip = sys.argv[1:], [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--note":
            skip = True
        elif not a.startswith("--note="):
            out.append(a)
    return " ".join(["python -m dloshape.experiments.hold_diagnosis", *out])


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/hold-diagnosis")
    parser.add_argument("--candidate", default="move-stop+settle")
    parser.add_argument("--cable", default="original")
    parser.add_argument("--targets", default="peer", choices=["peer", "rigid"])
    parser.add_argument("--indices", type=int, nargs="+", help="target indices (default: the study's first 10)")
    parser.add_argument("--time-limit", type=float, default=15.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--checkpoint", help="the model (default: the bundled one)")
    parser.add_argument("--model-name", help="its name in the table (default: the checkpoint's file stem)")
    parser.add_argument("--results", help="also publish the table into this folder (docs/results)")
    parser.add_argument("--note", default="")
    args = parser.parse_args()
    made = run_hold_diagnosis(args.out, args.candidate, args.cable, args.targets, args.indices, args.time_limit,
                              checkpoint=args.checkpoint, workers=args.workers, model=args.model_name)
    print(made.read_text())
    if args.results:
        from dloshape.results import publish

        page = made.with_name("page.md")
        page.write_text(_PAGE + made.read_text())
        print("published:", publish(page, "hold-diagnosis", args.results, command=_command(), note=args.note))

