"""Reach and hold: candidate controllers on the same trials, under the strict protocol.

Every candidate is a :class:`~dloshape.control.loop.TrialConfig` (controller, plan shape, DE budget,
the stop-and-settle rule) run on the same (cable, target, start) trials: ``peer``'s targets (8-14 s
of random motion, at least 15 cm RMS from the start) and, as a check on targets the generator never
made, rigid motions of the gripper pair (:func:`rigid_targets`). Success: RMSE < e held for
``hold`` seconds within T. Each finished trial is a journal line, so an interrupted study resumes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.control.controllers import ApproachConfig, SettleConfig
from dloshape.control.differential_evolution import DEConfig
from dloshape.control.ends import EndServoConfig
from dloshape.control.loop import Method, TrialConfig
from dloshape.control.mpc import MPCConfig
from dloshape.errors import ConfigError
from dloshape.experiments.presets import PAPER_MPC
from dloshape.jobs import Journal, run_journaled

__all__ = ["BUNDLED", "CANDIDATES", "StudyTrial", "model_key", "model_name", "row_label", "run_hold_study"]

BUNDLED = "bundled"  # the name of the default checkpoint in the study tables

# "Move, then stop": one command for 4 steps (0.2 s), then the arms stopped for 12 (0.6 s, about one
# period of the swing at 1.6 Hz), the last shape weighted: the plan is judged by where the cable
# settles, not by where it swings through. P 16, G 6: about the paper's arithmetic per step.
_MOVE_STOP = MPCConfig(horizon=16, move_steps=4, terminal_weight=4.0, de=DEConfig(population=16, generations=6))



def _peer(method: str = "mpc", mpc: MPCConfig = PAPER_MPC, settle: SettleConfig | None = None,
          max_command_step: float | None = None, approach: ApproachConfig | None = None) -> TrialConfig:
    """A trial under ``peer``'s protocol: e = 1.8 cm held 1 s, T = 30 s."""
    return TrialConfig(method=Method.parse(method), time_limit=30.0, tolerance=0.018, hold=1.0, mpc=mpc,
                       settle=settle, max_command_step=max_command_step, approach=approach)


# The same plan at about a third of the arithmetic (5 x 10 x 12 = 600 candidate steps), stopped for 8
# steps (0.4 s): what fits a 50 ms control period on a CPU without AVX-512 (bench-mpc-avx2.md).
_MOVE_STOP_LITE = MPCConfig(horizon=12, move_steps=4, terminal_weight=4.0, de=DEConfig(population=10, generations=4))

CANDIDATES: dict[str, TrialConfig] = {
    "paper": _peer(),
    "paper+settle": _peer(settle=SettleConfig()),
    "move-stop": _peer(mpc=_MOVE_STOP),
    "move-stop+settle": _peer(mpc=_MOVE_STOP, settle=SettleConfig()),
    "move-stop-lite+settle": _peer(mpc=_MOVE_STOP_LITE, settle=SettleConfig()),
    # the arms stop only below 0.8 cm instead of 1.2: more margin to e where the settled shape drifts
    "move-stop+settle-0.8": _peer(mpc=_MOVE_STOP, settle=SettleConfig(on_target=0.008)),
    # offset-free at rest: the model's drift with the arms stopped is taken as bias where the cable
    # moves slower than 5 cm/s (MPCConfig.rest_speed)
    "move-stop+settle+rest": _peer(mpc=dataclasses.replace(_MOVE_STOP, rest_speed=0.05), settle=SettleConfig()),
    # the same, real time: DE ends each step within 45 ms (of the 50 ms period), with the generations that fit
    "move-stop+settle+rest@45ms": _peer(mpc=dataclasses.replace(_MOVE_STOP, rest_speed=0.05, step_budget_ms=45.0),
                                        settle=SettleConfig()),
    # integral action: while the cable moves slower than 2 cm/s, 0.1 of its remaining error per step
    # is added to the shape the plan aims at (up to 3 cm RMS; MPCConfig.integral_gain)
    "move-stop+settle+integral": _peer(mpc=dataclasses.replace(_MOVE_STOP, integral_gain=0.1), settle=SettleConfig()),
    # the same, smooth: no joint's command changes by more than 0.1 rad/s a step (2 rad/s^2; a
    # reversal takes 0.3 s), the MPC planning within it (TrialConfig.max_command_step)
    "move-stop+settle+integral+smooth": _peer(mpc=dataclasses.replace(_MOVE_STOP, integral_gain=0.1),
                                              settle=SettleConfig(), max_command_step=0.1),
    # the final approach: within 2.5 cm and settled, a Jacobian servo on the cell's measured motion
    # (J from the model there, refined by Broyden's update) instead of the MPC; back above 4 cm
    "move-stop+settle+approach": _peer(mpc=_MOVE_STOP, settle=SettleConfig(), approach=ApproachConfig()),
    # no model: each gripper servoed, on the arms' kinematics, to the target's end node and end chord,
    # re-read from the cable whenever it has settled (look-then-move; dloshape.control.ends)
    "ends": dataclasses.replace(_peer("ends"), settle=None),
    # the same, smooth: no joint's command changes by more than 0.1 rad/s a step
    "ends+smooth": dataclasses.replace(_peer("ends"), settle=None, max_command_step=0.1),
    # the same, smooth by its own braking: accelerations within 2 rad/s^2, the speed following the
    # braking curve of the travel left (EndServoConfig.max_acceleration)
    "ends+accel": dataclasses.replace(_peer("ends"), settle=None, ends=EndServoConfig(max_acceleration=2.0)),
    "oracle": _peer("oracle"),
}


@dataclass(frozen=True)
class StudyTrial:
    candidate: str
    cable: str
    targets: str  # "peer" (the generator) or "rigid" (rigid motions of the gripper pair)
    target: int
    trial: int
    checkpoint: str
    model: str = BUNDLED  # the model's name in the table: "bundled" (the default checkpoint) or the user's

    def key(self, config: TrialConfig) -> str:
        digest = hashlib.sha256(json.dumps(dataclasses.asdict(config), sort_keys=True, default=str).encode())
        return (f"{self.candidate}|{self.cable}|{self.targets}|t{self.target}|s{self.trial}|"
                f"{digest.hexdigest()[:10]}{model_key(self.model)}")


def model_key(model: str) -> str:
    """The part of a journal key that names the model: nothing for the bundled one (its keys
    predate models), ``|m:<name>`` for another."""
    return "" if model == BUNDLED else f"|m:{model}"


def model_name(checkpoint: str | Path | None, name: str | None = None) -> tuple[str, str]:
    """(checkpoint path, its name in a study's table): the bundled model unless ``checkpoint`` is
    given, then ``name`` or the file's stem. A name other than the bundled one needs its own file."""
    from dloshape.pretrained import default_checkpoint

    if checkpoint is None:
        if name not in (None, BUNDLED):
            raise ConfigError(f"--model-name {name!r} needs --checkpoint")
        return str(default_checkpoint()), BUNDLED
    path = Path(checkpoint)
    if not path.is_file():
        raise ConfigError(f"checkpoint not found: {path}")
    label = name or path.stem
    if label == BUNDLED and path.resolve() != Path(default_checkpoint()).resolve():
        raise ConfigError(f"--model-name {BUNDLED!r} is the bundled model's; give this checkpoint another name")
    return str(path), label


def row_label(row: dict[str, Any]) -> str:
    """A journal row's candidate as the table names it: with its model unless that is the bundled one."""
    model = row.get("model", BUNDLED)
    return row["candidate"] if model == BUNDLED else f"{row['candidate']} @ {model}"


def _run(job: tuple[str, StudyTrial, TrialConfig]) -> dict[str, Any]:
    from dloshape.experiments.harness import run_shape_trial
    from dloshape.experiments.presets import cable_named
    from dloshape.experiments.targets import make_target
    from dloshape.models import load_model
    from dloshape.runtime import torch_threads

    key, task, config = job
    cable = cable_named(task.cable)
    with torch_threads(1):
        model = load_model(task.checkpoint)
        if task.targets == "peer":
            made = make_target(cable, task.target, motion_seconds=(8.0, 14.0))
        else:
            from dloshape.experiments.targets import rigid_target

            made = rigid_target(cable, task.target)
        run = run_shape_trial(model, cable, made.positions, config, start=task.trial,
                              target_joints=made.joint_positions, log=lambda _s: None)
    res = run.result
    errors = np.asarray(res.errors)
    return {"key": key, **dataclasses.asdict(task), **res.to_dict(), "start_error_m": float(errors[0]),
            "errors": [round(float(e), 5) for e in errors]}


def run_hold_study(out: str | Path, candidates: list[str], cable: str = "original", targets: str = "peer",
                   count: int = 10, trials: int = 1, checkpoint: str | None = None, workers: int = 2,
                   model: str | None = None) -> Path:
    """Run (or resume) ``candidates`` on ``count`` targets x ``trials`` starts; writes ``study.md``.

    ``checkpoint`` (default: the bundled model) and its table name ``model`` (default: the file's stem)."""
    from dloshape.experiments.presets import TABLE3_PRESETS, cable_named
    from dloshape.experiments.targets import select_targets

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, label = model_name(checkpoint, model)
    if count == 0:  # only the table and the figure, from the journal
        indices = []
    elif targets == "peer":
        p = TABLE3_PRESETS["peer"]
        indices = select_targets(cable_named(cable), count, p.target_motion, p.min_distance)
    else:
        indices = list(range(count))
    journal = Journal(out / "results.jsonl")
    done = journal.load()
    jobs = []
    for t in indices:
        for j in range(trials):
            for name in candidates:
                task = StudyTrial(name, cable, targets, t, j, ckpt, label)
                key = task.key(CANDIDATES[name])
                if key not in done:
                    jobs.append((key, task, CANDIDATES[name]))
    run_journaled(_run, jobs, journal, done, workers=workers, desc="hold study", unit="trial")
    rows = latest_rows(list(done.values()))
    md = out / "study.md"
    labels = _labels(rows)
    picture = plot_errors(rows, labels, out / "errors.png")
    md.write_text(_HEADER + study_markdown(rows, labels)
                  + (f"\n![error over time]({picture.name})\n" if picture else ""))
    return md


_HEADER = """# Reach and hold: candidate controllers on the same trials

Success: shape RMSE below e = 1.8 cm held for 1 s within T = 30 s (`peer`'s protocol), from the
perturbed start configurations. `peer` targets: 8-14 s of random motion, at least 15 cm RMS from
the nominal start (the benchmark's generator); `rigid` targets: the gripper pair moved as one rigid
body from home (a shift of up to 15/15/10 cm and a yaw of up to 45 degrees), a set the candidates
were not chosen on. Every candidate runs the same (target, start) trials; the oracle is the joint
servo to the target's recorded joints. Time to hold: when the held second ended (successes).
Compute: the controller's mean time per step on this machine, one trial per core (two in
parallel), the model in fp32. Command step: the largest change of one joint's applied command from
one control step to the next (over the trials), and its RMS over steps and joints (smoothness; the
bound is 0.3 rad/s, so a full reversal is 0.6). Candidates (`dloshape.experiments.hold_study.CANDIDATES`):

- `paper`: the paper's MPC (H = 5, one command held over it, P 32, G 10);
- `move-stop`: one command for 4 steps, then the arms stopped for 12, the last shape weighted 4x
  (P 16, G 6; the default's `HOLD_MPC`); `move-stop-lite`: the same for 4 + 8 steps, P 10, G 4;
- `+settle`: with the stop-and-settle rule (stop while within 1.2 cm, or while within 3 cm and the
  cable moves faster than 2 cm/s RMS; `-0.8`: stop within 0.8 cm);
- `+rest`: offset-free at rest (where the cable moves slower than 5 cm/s, the model's drift with the
  arms stopped is taken as its bias and removed from every prediction; `MPCConfig.rest_speed`);
  `@45ms`: the same, real time: DE ends each step within 45 ms with the generations that fit
  (`MPCConfig.step_budget_ms`);
- `+integral`: integral action (while the cable moves slower than 2 cm/s, 0.1 of its remaining
  error per step is added to the shape the plan aims at, up to 3 cm RMS; `MPCConfig.integral_gain`);
  `+smooth`: no joint's command changes by more than 0.1 rad/s from one step to the next (the MPC
  plans within it; the settle rule's stops become ramps; `TrialConfig.max_command_step`);
- `ends`: no model (`--method ends`): each gripper is servoed on the arms' kinematics so that the
  cable's end node and its chord to the next node reach the target's, and the two are re-read in
  the gripper's frame from the measured cable whenever it has settled (below 1 cm/s for 0.5 s;
  look-then-move; a reading is kept only while the settled error improves; joints within 0.3 rad
  of a limit weighted out); `ends+smooth`: the same within the rate limit above; `ends+accel`: the
  same with its own acceleration bound, 2 rad/s^2, braking on the travel left
  (`EndServoConfig.max_acceleration`);
- `+approach`: the final approach (within 2.5 cm and settled, below 2 cm/s, a Jacobian servo takes
  over: J from the model's finite differences there, refined by Broyden's update from the cable's
  measured motion; the MPC again above 4 cm; `TrialConfig.approach`).

`X @ name`: candidate X with the model `name` in place of the bundled one (the note says how that
model was trained).

Compute per step depends on what else ran on the machine at the time (the stamp and the note say);
`dloshape bench mpc` is the reference for speed.

"""


def latest_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per trial (candidate and model, cable, target set, target, start), the last in the
    journal: a trial run again under another protocol digest (the protocol gained a setting) is
    counted once, as its latest run."""
    latest: dict[tuple[Any, ...], dict[str, Any]] = {}
    for row in rows:
        latest[(row_label(row), row["cable"], row["targets"], row["target"], row["trial"])] = row
    return list(latest.values())


def _labels(rows: list[dict[str, Any]]) -> list[str]:
    """The table's rows in order: each candidate, the bundled model first, then the others by name."""
    seen = {row_label(r) for r in rows}
    ordered = []
    for name in CANDIDATES:
        ordered += sorted((x for x in seen if x == name or x.startswith(f"{name} @ ")), key=lambda x: (x != name, x))
    return ordered


def plot_errors(rows: list[dict[str, Any]], candidates: list[str], path: Path, period: float = 0.05,
                tolerance: float = 0.018) -> Path | None:
    """A PNG of the original cable's trials: each candidate's shape error over time (median over its
    trials, and the 25-75 % band; a finished trial keeps its last error), on a log scale, with the
    tolerance."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    # the panels of the original cable, where every candidate ran (the table has every cable)
    groups = sorted({(r["cable"], r["targets"]) for r in rows if r["cable"] == "original"})
    if not groups:
        return None
    columns = min(len(groups), 4)
    lines = -(-len(groups) // columns)
    fig = Figure(figsize=(5.5 * columns, 4 * lines))
    axes = fig.subplots(lines, columns, squeeze=False).ravel()
    for ax in axes[len(groups):]:
        ax.set_visible(False)
    for ax, (cable, kind) in zip(axes, groups, strict=False):
        for name in candidates:
            mine = [r["errors"] for r in rows
                    if row_label(r) == name and r["targets"] == kind and r["cable"] == cable and r.get("errors")]
            if not mine:
                continue
            length = max(len(e) for e in mine)
            padded = np.array([e + [e[-1]] * (length - len(e)) for e in mine])
            t = np.arange(length) * period
            colour = colormaps["tab20"](candidates.index(name) % 20)  # one colour per candidate in every panel
            ax.plot(t, 100 * np.median(padded, axis=0), color=colour, label=f"{name} ({len(mine)})")
            ax.fill_between(t, 100 * np.quantile(padded, 0.25, axis=0), 100 * np.quantile(padded, 0.75, axis=0),
                            color=colour, alpha=0.15)
        ax.axhline(100 * tolerance, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("shape RMSE [cm], median and 25-75 %")
        ax.set_title(f"{cable}, {kind} targets", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def _failures(rows: list[dict[str, Any]]) -> str:
    """The failures that are not a timeout (overextension, contact, ...), counted by kind."""
    kinds = [r["failure"] for r in rows if r.get("failure") not in (None, "timeout")]
    return ", ".join(f"{kinds.count(k)} {k}" for k in sorted(set(kinds))) or "none"


def study_markdown(rows: list[dict[str, Any]], candidates: list[str]) -> str:
    from dloshape.experiments.campaign import wilson_interval

    lines = ["| cable | targets | candidate | success [95 % CI] | time to hold [s], median / p90 | "
             "final error [cm], median | compute per step [ms] | command step [rad/s], max / RMS | "
             "failures other than timeout |", "|---|---|---|---|---|---|---|---|---|"]
    for cable, kind in sorted({(r["cable"], r["targets"]) for r in rows}, key=lambda g: (g[0] != "original", g)):
        for name in candidates:
            mine = [r for r in rows if row_label(r) == name and r["targets"] == kind and r["cable"] == cable]
            if not mine:
                continue
            ok = [r for r in mine if r["success"]]
            low, high = wilson_interval(len(ok), len(mine))
            times = [r["time_s"] for r in ok]
            held = f"{np.median(times):.1f} / {np.quantile(times, 0.9):.1f}" if times else "—"
            rate = f"{len(ok)}/{len(mine)} [{100 * low:.0f}, {100 * high:.0f}]"
            smooth = [r for r in mine if "max_command_step" in r]  # (rows from before it was recorded lack it)
            steps = (f"{max(r['max_command_step'] for r in smooth):.2f} / "
                     f"{np.sqrt(np.mean([r['rms_command_step'] ** 2 for r in smooth])):.3f}") if smooth else "—"
            lines.append(f"| {cable} | {kind} | {name} | {rate} | {held} | "
                         f"{100 * np.median([r['final_error_m'] for r in mine]):.2f} | "
                         f"{np.mean([r['mpc_step_ms_mean'] for r in mine]):.0f} | {steps} | {_failures(mine)} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/hold-study")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    parser.add_argument("--cable", default="original")
    parser.add_argument("--targets", default="peer", choices=["peer", "rigid"])
    parser.add_argument("--count", type=int, default=10, help="targets (0: only write the table from the journal)")
    parser.add_argument("--trials", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--checkpoint", help="the model (default: the bundled one)")
    parser.add_argument("--model-name", help="its name in the table (default: the checkpoint's file stem)")
    parser.add_argument("--results", help="also publish the study into this folder (docs/results)")
    parser.add_argument("--note", default="", help="a paragraph under the published page's stamp (how the "
                        "journal's trials were run)")
    args = parser.parse_args()
    made = run_hold_study(args.out, args.candidates, args.cable, args.targets, args.count, args.trials,
                          checkpoint=args.checkpoint, workers=args.workers, model=args.model_name)
    print(made.read_text())
    if args.results:
        from dloshape.results import publish

        print("published:", publish(made, "hold-study", args.results, note=args.note))
