"""``dloshape reproduce table3|table4``: closed-loop trials for every (cable, method) row of Table III,
or of Table IV run in the simulator on what the stereo cameras see (perception in the loop).

Each trial (cable, method, target k, start j) is independent and deterministic; finished trials
are appended to ``results.jsonl`` as they end, so an interrupted campaign resumes where it
stopped. Trials run in worker processes (one PyTorch thread each) or on Ray.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.control.loop import TrialConfig
from dloshape.control.mpc import HOLD_MPC
from dloshape.experiments.presets import (
    PAPER_TABLE3,
    PAPER_TABLE4,
    TABLE3_PRESETS,
    TABLE4_PRESETS,
    Table3Preset,
    cable_named,
    pick,
)
from dloshape.jobs import Journal, run_jobs

__all__ = ["TrialRecord", "TrialTask", "plot_success_vs_distance", "preset_task", "run_interpolation_comparison",
           "run_table3", "run_table4", "table3_markdown", "trial_key", "wilson_interval"]


def trial_key(cable: str, method: str, target: int, trial: int) -> str:
    return f"{cable}|{method}|t{target}|s{trial}"


@dataclass(frozen=True)
class TrialTask:
    """One closed-loop trial of a campaign: cable, method, target k and start configuration j.

    Attributes:
        cable, method, target, trial: The row and the (target, start) pair.
        checkpoint: The model file.
        config: Every setting of the trial, as ``run_trial`` takes it (the preset's protocol with
            the row's method; :class:`~dloshape.control.loop.TrialConfig`).
        target_motion: Seconds of random motion that make the targets (the presets' difficulty).
        perception: Observe through the stereo cameras (Table IV's protocol).
        target_positions, target_joints: A target given as data (the dataset's frames), instead of
            the generator's target ``target``.
        home_start: Start from the nominal home configuration (trials then differ by their DE seed,
            which ``config`` carries).
        label: Tells apart trials of the same row run with other settings in one journal (the
            interpolation study runs each trial twice).
    """

    cable: str
    method: str
    target: int
    trial: int
    checkpoint: str
    config: TrialConfig
    target_motion: tuple[float, float] = (2.0, 5.0)
    perception: bool = False
    target_positions: tuple[tuple[float, float, float], ...] | None = None
    target_joints: tuple[float, ...] | None = None
    home_start: bool = False
    label: str = ""

    def key(self, model_sha256: str) -> str:
        """The journal key: the trial, and a digest of everything else that changes its result (the
        model file's contents, the trial protocol, the target motion, perception, the cable's spec and
        the physics version). A journal resumed with other settings then never mixes in their
        trials. The settings of the controllers a trial does not run are left out."""
        from dloshape.sim.scene import PHYSICS_VERSION

        settings = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("checkpoint", "label")}
        method = self.config.method  # the settings of controllers this trial does not run change nothing:
        unused = {"mpc", "jacobian", "oracle", "ends"} - {method.controller}  # tuning one keeps the others'
        unused |= {"online"} if not method.online else set()  # trials
        unused |= {"approach"} if method.controller != "mpc" else set()
        for name in unused:
            del settings["config"][name]
        if self.config.precision != "fp32":  # bf16 trials run on AMX or oneDNN: their journals must not mix
            from dloshape.control.mpc import ExactCheck
            from dloshape.models.fast import bf16_kernel

            settings["bf16_kernel"] = bf16_kernel()
            settings["exact_check"] = [ExactCheck.cost_error, ExactCheck.span_error]
        settings.update(model_sha256=model_sha256, cable_spec=cable_named(self.cable).to_dict(),
                        physics_version=PHYSICS_VERSION)
        digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:12]
        base = trial_key(self.cable, self.method, self.target, self.trial)
        return f"{base}|{self.label}|{digest}" if self.label else f"{base}|{digest}"


@dataclass(frozen=True)
class TrialRecord:
    """A finished trial, as its journal line holds it."""

    key: str
    cable: str
    method: str
    target: int
    trial: int
    interpolation: str
    success: bool
    failure: str | None
    final_error_m: float
    time_s: float
    steps: int
    mpc_step_ms_mean: float
    online_restorations: int = 0
    start_error_m: float = float("nan")
    time_to_threshold_s: float | None = None
    mean_error_m: float = float("nan")
    settled_steps: int = 0
    max_command_step: float = float("nan")
    rms_command_step: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, row: dict[str, Any], path: Path) -> TrialRecord:
        from dloshape.errors import DataError

        names = {f.name for f in dataclasses.fields(cls)}
        try:
            return cls(**{k: v for k, v in row.items() if k in names})
        except TypeError as exc:
            raise DataError(f"{path}: entry {row.get('key')!r} is not a trial record ({exc})") from None


def _file_digest(path: str | Path) -> str:
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def _keyed(tasks: list[TrialTask]) -> list[tuple[str, TrialTask]]:
    hashes: dict[str, str] = {}
    for task in tasks:
        if task.checkpoint not in hashes:
            hashes[task.checkpoint] = _file_digest(task.checkpoint)
    return [(task.key(hashes[task.checkpoint]), task) for task in tasks]


def _run_one(job: tuple[str, TrialTask]) -> TrialRecord:
    from dloshape.runtime import torch_threads

    with torch_threads(1):  # one trial per core
        return _trial(*job)


def _trial(key: str, task: TrialTask) -> TrialRecord:
    from dloshape.experiments.harness import PerceptionLostError, run_shape_trial
    from dloshape.experiments.targets import make_target
    from dloshape.models import load_model

    cable = cable_named(task.cable)
    model = load_model(task.checkpoint)
    if task.target_positions is not None:
        positions = np.asarray(task.target_positions, dtype=float)
        joints = None if task.target_joints is None else np.asarray(task.target_joints, dtype=float)
    else:
        made = make_target(cable, task.target, motion_seconds=task.target_motion)
        positions, joints = made.positions, made.joint_positions
    try:
        run = run_shape_trial(model, cable, positions, task.config, start=None if task.home_start else task.trial,
                              perception=task.perception, target_joints=joints)
    except PerceptionLostError:
        return TrialRecord(key, task.cable, task.method, task.target, task.trial, task.config.interpolation,
                           success=False, failure="perception_lost", final_error_m=float("nan"), time_s=0.0, steps=0,
                           mpc_step_ms_mean=0.0)
    return TrialRecord(key, task.cable, task.method, task.target, task.trial, task.config.interpolation,
                       start_error_m=run.result.errors[0], **run.result.to_dict())


def _campaign(tasks: list[TrialTask], out: Path, workers: int, backend: str, quiet: bool,
              label: str) -> list[TrialRecord]:
    """Run (or resume) ``tasks``, journalled in ``out/results.jsonl``; their records, in task order."""
    from tqdm import tqdm

    journal = Journal(out / "results.jsonl")
    done = {k: TrialRecord.from_json(row, journal.path) for k, row in journal.load().items()}
    keyed = _keyed(tasks)
    todo = [(k, t) for k, t in keyed if k not in done]
    bar = tqdm(total=len(keyed), initial=len(keyed) - len(todo), unit="trial", desc=label, disable=quiet)

    def keep(record: TrialRecord) -> None:
        journal.append(record.to_json())
        done[record.key] = record
        bar.update(1)

    try:
        run_jobs(_run_one, todo, keep, workers=workers, backend=backend, in_flight=1)
    finally:
        bar.close()
    return [done[k] for k, _ in keyed if k in done]


# scripts/make_pretrained.sh writes the bundled model's dataset data/original.h5; the dataset protocol
# reads data/<cable>.h5.
DEFAULT_TARGET_DATA = Path("data")


def preset_task(p: Table3Preset, cable: str, method: str, target: int, trial: int, checkpoint: str, *,
                perception: bool = False, interpolation: str | None = None, label: str = "",
                **given: Any) -> TrialTask:
    """Trial ``(target, trial)`` of row ``(cable, method)`` with preset ``p``'s protocol, whole
    (``interpolation``: another node-count mapping than the protocol's; ``given``: a target given as
    data). Every campaign builds its trials here, so that none drops a setting of its preset."""
    from dloshape.control.loop import Method

    config = dataclasses.replace(p.protocol, method=Method.parse(method))
    if p.home_start:  # every trial starts from home: they differ by DE's seed
        config = dataclasses.replace(config, mpc=dataclasses.replace(config.mpc, seed=trial))
    if interpolation is not None:
        config = dataclasses.replace(config, interpolation=interpolation)
    return TrialTask(cable, method, target, trial, checkpoint, config, p.target_motion, perception=perception,
                     home_start=p.home_start, label=label, **given)


def run_table3(preset: str, out: str | Path, checkpoint: str | Path | None = None, workers: int = 2,
               backend: str = "processes", quiet: bool = False, data: str | Path | None = None) -> Path:
    """Run (or resume) the campaign and write ``table3.md``; returns its path. ``data``: the folder
    of ``<cable>.h5`` datasets a ``dataset`` preset draws its targets from (default ``data/``)."""
    from dloshape.pretrained import default_checkpoint

    p = pick(TABLE3_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = str(checkpoint or default_checkpoint())
    chosen = {c: _targets(c, p, data, out) for c in dict.fromkeys(c for c, _ in p.rows)}  # each cable once
    tasks = [preset_task(p, c, m, t, j, ckpt, **given)
             for c, m in p.rows for t, given in chosen[c] for j in range(p.trials)]
    records = _campaign(tasks, out, workers, backend, quiet, "table3")
    md = out / "table3.md"
    md.write_text(table3_markdown(records, p, preset))
    plot_success_vs_distance(records, out / "table3_success.png", title=f"Table III protocol, {preset} preset")
    return md


def _targets(cable: str, preset: Table3Preset, data: str | Path | None,
             out: Path | None = None) -> list[tuple[int, dict[str, Any]]]:
    """The preset's targets of ``cable``: (index, the target as data where it comes from a dataset).

    Generated targets chosen by their distance from the start are simulated one by one until enough
    qualify (minutes for a preset of many cables); ``out/targets.json`` keeps the choice, under a
    digest of everything it depends on, so that a resumed campaign does not simulate them again."""
    from dloshape.errors import ConfigError
    from dloshape.experiments.targets import dataset_targets, select_targets

    if preset.targets_from == "generator":
        if preset.min_distance <= 0:
            return [(k, {}) for k in range(preset.targets)]
        from dloshape.sim.scene import PHYSICS_VERSION

        spec = cable_named(cable)
        key = hashlib.sha256(json.dumps([spec.to_dict(), preset.targets, preset.target_motion, preset.min_distance,
                                         PHYSICS_VERSION], sort_keys=True).encode()).hexdigest()[:16]
        cache = out / "targets.json" if out is not None else None
        known = json.loads(cache.read_text()) if cache is not None and cache.is_file() else {}
        if key not in known:
            known[key] = select_targets(spec, preset.targets, preset.target_motion, preset.min_distance)
            if cache is not None:  # written whole, then moved in place: never half a file
                part = cache.with_suffix(".json.part")
                part.write_text(json.dumps(known, indent=1))
                part.replace(cache)
        return [(int(k), {}) for k in known[key]]
    path = Path(data or DEFAULT_TARGET_DATA) / f"{cable}.h5"
    if not path.is_file():
        raise ConfigError(f"the {preset.targets_from} protocol draws {cable}'s targets from {path}, which does not "
                          f"exist: dloshape collect --cable {cable} --episodes 300 --out {path}")
    return [(t.index, {"target_positions": tuple(map(tuple, t.positions.tolist())),
                       "target_joints": tuple(t.joint_positions.tolist())})
            for t in dataset_targets(path, preset.targets, min_time=preset.target_min_time)]


def run_table4(preset: str, out: str | Path, checkpoint: str | Path | None = None, workers: int = 2,
               backend: str = "processes", quiet: bool = False) -> Path:
    """Table IV's rows and protocol in the simulator, perception in the loop; writes ``table4.md``.

    ``checkpoint`` is required: a model of the real cables' n = 7 nodes, trained at the rate the loop
    should run at (the paper's 5 Hz: ``dloshape collect --cable real_original --fps 5`` + ``train``).
    """
    from dloshape.errors import ConfigError
    from dloshape.models import load_model

    p = pick(TABLE4_PRESETS, preset)
    if checkpoint is None:
        raise ConfigError("table4 needs --checkpoint: a model of the real cables (n = 7), e.g. trained at 5 fps")
    spec = load_model(checkpoint).spec
    if spec.nodes != 7:
        raise ConfigError(f"table4 needs a model of the real cables' 7 nodes; {checkpoint} has {spec.nodes}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [preset_task(p, c, m, t, j, str(checkpoint), perception=True, **given)
             for c, m in p.rows for t, given in _targets(c, p, None) for j in range(p.trials)]
    records = _campaign(tasks, out, workers, backend, quiet, "table4")
    md = out / "table4.md"
    md.write_text(table3_markdown(records, p, preset, table=4))
    rows: dict[str, list[int]] = {}
    for r in records:  # this run's trials only (the journal may hold others' with other settings)
        row = rows.setdefault(f"{r.cable} {r.method}", [0, 0])
        row[0] += int(r.success)
        row[1] += 1
    (out / "summary.json").write_text(json.dumps({"rows": rows, "successes": sum(v[0] for v in rows.values()),
                                                  "trials": sum(v[1] for v in rows.values())}, indent=1))
    plot_success_vs_distance(records, out / "table4_success.png", title=f"Table IV protocol, {preset} preset")
    return md


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default): sound at 0 and at n successes,
    where the normal approximation collapses to a point."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, not off by rounding
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def table3_markdown(rows: list[TrialRecord], preset: Table3Preset, name: str, table: int = 3) -> str:
    """Achieved targets, success rate, mean error and time of successful trials, beside the paper's
    (Table III, or Table IV with ``table=4``), then the statistics of every row: the success rate's
    95 % Wilson interval, time to threshold, the final error of all runs, the error averaged over
    time and the compute per step."""
    paper_table, paper_targets, paper_trials = (PAPER_TABLE3, 10, 30) if table == 3 else (PAPER_TABLE4, 5, 15)
    lines = ["| cable | method | achieved targets | success rate | error [m] | time [s] |", "|---|---|---|---|---|---|"]
    stats = ["| cable | method | success [95 % CI] | time to threshold [s], median | time to hold [s], median / p90 | "
             "final error, all runs [cm] | error averaged over time [cm] | compute per step [ms] |",
             "|---|---|---|---|---|---|---|---|"]
    for cable, method in preset.rows:
        mine = [r for r in rows if r.cable == cable and r.method == method]
        ok = [r for r in mine if r.success]
        achieved = len({r.target for r in ok})
        paper = paper_table.get((cable, method))
        err = f"{np.mean([r.final_error_m for r in ok]):.4f}" if ok else "—"
        tim = f"{np.mean([r.time_s for r in ok]):.2f}" if ok else "—"
        if paper is None:  # a row beyond the paper's
            lines.append(f"| {cable} | {method} | {achieved}/{preset.targets} (—) | {len(ok)}/{len(mine)} (—) | "
                         f"{err} (—) | {tim} (—) |")
        else:
            lines.append(f"| {cable} | {method} | {achieved}/{preset.targets} ({paper.achieved_targets}/"
                         f"{paper_targets}) | {len(ok)}/{len(mine)} ({paper.successes}/{paper_trials}) | {err} "
                         f"({paper.error_m:.4f}) | {tim} ({paper.time_s:.2f}) |")
        low, high = wilson_interval(len(ok), len(mine))
        rate = f"{100 * len(ok) / max(len(mine), 1):.0f} % [{100 * low:.0f}, {100 * high:.0f}]"
        reached = [r.time_to_threshold_s for r in mine if r.time_to_threshold_s is not None]
        to_threshold = (f"{np.median(reached):.2f} ({len(reached)}/{len(mine)} reached)" if reached
                        else f"— (0/{len(mine)} reached)")
        held = [r.time_s for r in ok]  # a success ends the trial: its time is when the hold was complete
        to_hold = f"{np.median(held):.2f} / {np.quantile(held, 0.9):.2f}" if held else "—"
        finals = [r.final_error_m for r in mine if np.isfinite(r.final_error_m)]
        averaged = [r.mean_error_m for r in mine if np.isfinite(r.mean_error_m)]
        final = f"{100 * np.mean(finals):.2f}" if finals else "—"
        over_time = f"{100 * np.mean(averaged):.2f}" if averaged else "—"
        compute = f"{np.mean([r.mpc_step_ms_mean for r in mine]):.1f}" if mine else "—"
        stats.append(f"| {cable} | {method} | {rate} | {to_threshold} | {to_hold} | {final} | {over_time} "
                     f"| {compute} |")
    failures: dict[str, int] = {}
    for r in rows:
        if r.failure:
            failures[r.failure] = failures.get(r.failure, 0) + 1
    title = ("Table III, reproduced" if table == 3 else
             "Table IV's protocol in the simulator, perception in the loop (paper: real world)")
    trial = preset.protocol
    mpc_rows = any(m.startswith("mpc") for _, m in preset.rows)
    options = [f"held {trial.hold:g} s" if trial.hold else "",
               f"latency K = {trial.latency}" if trial.latency else "",
               f"noise {100 * trial.noise:g} cm" if trial.noise else "",
               f"targets >= {100 * preset.min_distance:g} cm from the start" if preset.min_distance else "",
               f"MPC model in {trial.precision}" if trial.precision != "fp32" and mpc_rows else "",
               f"MPC horizon H = {trial.mpc.horizon}" if trial.mpc.horizon != 5 and trial.mpc != HOLD_MPC else "",
               "the default MPC (hold: move, then stop, with the settle rule)"
               if trial.mpc == HOLD_MPC and mpc_rows else "",
               f"commands change by at most {trial.max_command_step:g} rad/s a step" if trial.max_command_step else ""]
    extra = "".join(f", {o}" for o in options if o)
    return (f"# {title} ({name} preset: {preset.targets} targets x {preset.trials} trials, "
            f"T = {trial.time_limit:g} s, e = {100 * trial.tolerance:g} cm{extra})\n\nEach cell: ours (paper). "
            "Error and time are means over successful trials.\n\n" + _oracle_verdict(rows) + "\n".join(lines)
            + f"\n\nFailures: {json.dumps(failures) if failures else 'none'}\n\n## Statistics\n\n"
            "Success rates with 95 % Wilson intervals; time to threshold: the first time the error was below e "
            "(median over the runs that got there); time to hold: when the successful runs had held it (median, "
            "90th percentile); final error and time-averaged error over all runs; compute: "
            "the controller's mean time per step.\n\n" + "\n".join(stats) + "\n")


def _oracle_verdict(rows: list[TrialRecord]) -> str:
    """A sentence on what the oracle's score says about the protocol (empty without oracle trials)."""
    oracle = [r for r in rows if r.method == "oracle"]
    if not oracle:
        return ""
    rate = float(np.mean([r.success for r in oracle]))
    times = [r.time_to_threshold_s for r in oracle if r.time_to_threshold_s is not None]
    median = f", reaching e in a median {np.median(times):.1f} s" if times else ""
    share = (f"The oracle (a joint servo to the target's recorded joints, no model) succeeds in {100 * rate:.0f} %"
             f"{median}")
    if rate >= 0.95:
        return f"{share}: on this protocol, success mostly measures gripper matching, not shape control.\n\n"
    return f"{share}: matching the target's grippers does not suffice here.\n\n"


def plot_success_vs_distance(rows: list[TrialRecord], path: Path, title: str = "", bins: int = 5) -> Path | None:
    """A PNG: success rate against the start-to-target distance (RMS), one line per method; ``None``
    when the records carry no start distance (a journal of an older format)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, no figure registry

    known = [r for r in rows if np.isfinite(r.start_error_m)]
    if not known:
        return None
    distances = np.array([r.start_error_m for r in known])
    edges = np.quantile(distances, np.linspace(0, 1, bins + 1))
    edges[-1] += 1e-9
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for method in sorted({r.method for r in known}):
        mine = [r for r in known if r.method == method]
        d = np.array([r.start_error_m for r in mine])
        ok = np.array([r.success for r in mine], dtype=float)
        which = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
        centres = [100 * d[which == b].mean() for b in range(bins) if (which == b).any()]
        rates = [100 * ok[which == b].mean() for b in range(bins) if (which == b).any()]
        ax.plot(centres, rates, marker="o", label=method)
    ax.set_xlabel("start-to-target distance, RMS [cm]")
    ax.set_ylabel("success [%]")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def run_interpolation_comparison(preset: str, out: str | Path, checkpoint: str | Path | None = None,
                                 workers: int = 2, backend: str = "processes", quiet: bool = False) -> Path:
    """Index-based (Eq. 8) against arc-length interpolation on the n = 28 and n = 12 cables.

    Two measures: the round-trip representation error of each target shape (n -> the model's 24
    nodes -> n, no model involved), and closed-loop MPC+OL+I trials with either method.
    """
    from dloshape.control.interpolate import interpolation_matrix, resample_nodes
    from dloshape.experiments.targets import make_target
    from dloshape.pretrained import default_checkpoint
    from dloshape.sim import CABLES

    p = pick(TABLE3_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = str(checkpoint or default_checkpoint())
    cables, methods = ("more_nodes", "less_nodes"), ("index", "arclength")
    lines = ["| cable | n | interpolation | round-trip error [mm], mean / max over targets |", "|---|---|---|---|"]
    for c in cables:
        n = CABLES[c].n_nodes
        shapes = [make_target(CABLES[c], k).positions for k in range(p.targets)]
        for method in methods:
            back = interpolation_matrix(24, n, method)
            errs = [1000 * float(np.sqrt(((back @ resample_nodes(s, 24, method) - s) ** 2).sum(-1).mean()))
                    for s in shapes]
            lines.append(f"| {c} | {n} | {method} | {np.mean(errs):.2f} / {np.max(errs):.2f} |")
    tasks = [preset_task(p, c, "mpc+ol+i", t, j, ckpt, interpolation=method, label=method)
             for c in cables for method in methods for t in range(p.targets) for j in range(p.trials)]
    records = _campaign(tasks, out, workers, backend, quiet, "interpolation")
    lines += ["", "| cable | interpolation | success rate | error [m] | time [s] |", "|---|---|---|---|---|"]
    for c in cables:
        for method in methods:
            mine = [r for r in records if r.cable == c and r.interpolation == method]
            ok = [r for r in mine if r.success]
            err = f"{np.mean([r.final_error_m for r in ok]):.4f}" if ok else "—"
            tim = f"{np.mean([r.time_s for r in ok]):.2f}" if ok else "—"
            lines.append(f"| {c} | {method} | {len(ok)}/{len(mine)} | {err} | {tim} |")
    md = out / "interpolation.md"
    md.write_text(f"# Interpolation: index-based (Eq. 8) vs arc-length ({preset} preset)\n\n" + "\n".join(lines)
                  + "\n")
    return md
