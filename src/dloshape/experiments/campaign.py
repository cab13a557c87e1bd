"""``dloshape reproduce table3|table4``: closed-loop trials for every (cable, method) row of Table III,
or of Table IV run in the simulator on what the stereo cameras see (perception in the loop).

Each trial (cable, method, target k, start j) is independent and deterministic; finished trials
are appended to ``results.jsonl`` as they end, so an interrupted campaign resumes where it
stopped. Trials run in worker processes (one PyTorch thread each) or on Ray.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.experiments.presets import (
    PAPER_TABLE3,
    PAPER_TABLE4,
    TABLE3_PRESETS,
    TABLE4_PRESETS,
    Table3Preset,
    pick,
)
from dloshape.jobs import run_jobs

__all__ = ["run_interpolation_comparison", "run_table3", "run_table4", "table3_markdown", "trial_key"]


def trial_key(cable: str, method: str, target: int, trial: int) -> str:
    return f"{cable}|{method}|t{target}|s{trial}"


def _file_digest(path: str | Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def _with_settings_keys(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Append to every task's key a digest of everything that changes its result besides the key's own
    fields: the model file's contents, the time limit, the tolerance, the target motion, perception,
    interpolation, the cable's spec and the physics version. A journal resumed with other settings
    then never mixes in their trials."""
    import hashlib

    from dloshape.sim.cable import CABLES
    from dloshape.sim.scene import PHYSICS_VERSION

    hashes: dict[str, str] = {}
    keyed = []
    for task in tasks:
        ckpt = str(task["checkpoint"])
        if ckpt not in hashes:
            hashes[ckpt] = _file_digest(ckpt)
        settings = {k: v for k, v in task.items() if k not in ("key", "checkpoint")}
        settings["model_sha256"] = hashes[ckpt]
        settings["cable_spec"] = CABLES[task["cable"]].to_dict()
        settings["physics_version"] = PHYSICS_VERSION
        digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:12]
        keyed.append({**task, "key": f"{task['key']}|{digest}"})
    return keyed


def _run_one(task: dict[str, Any]) -> dict[str, Any]:
    from dloshape.runtime import torch_threads

    with torch_threads(1):  # one trial per core
        return _trial(task)


def _trial(task: dict[str, Any]) -> dict[str, Any]:
    from dloshape.control.loop import TrialConfig, run_trial
    from dloshape.experiments.targets import make_target, trial_cell
    from dloshape.models import load_model
    from dloshape.models.checkpoint import model_fps
    from dloshape.sim import CABLES

    cable = CABLES[task["cable"]]
    model = load_model(task["checkpoint"])
    target = make_target(cable, task["target"], motion_seconds=tuple(task.get("target_motion", (2.0, 5.0)))).positions
    # The cell runs at the rate the model was trained at (a 5 fps model: the paper's 5 Hz loop).
    _, cell, start = trial_cell(cable, model_fps(model), task["trial"], perception=bool(task.get("perception")))
    keys = ("key", "cable", "method", "target", "trial", "interpolation")
    head = {k: task[k] for k in keys if k in task}
    if start.status.perception_lost:
        return {**head, "success": False, "failure": "perception_lost", "final_error_m": float("nan"),
                "time_s": 0.0, "steps": 0, "mpc_step_ms_mean": 0.0, "online_restorations": 0}
    config = TrialConfig(method=task["method"], time_limit=task["time_limit"], tolerance=task["tolerance"],
                         interpolation=task.get("interpolation", "index"))
    result = run_trial(cell, model, target, config, start=start)
    return {**head, **result.to_dict()}


def run_table3(preset: str, out: str | Path, checkpoint: str | Path | None = None, workers: int = 2,
               backend: str = "processes", quiet: bool = False) -> Path:
    """Run (or resume) the campaign and write ``table3.md``; returns its path."""
    from dloshape.pretrained import default_checkpoint

    p = pick(TABLE3_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = str(checkpoint or default_checkpoint())
    results_path = out / "results.jsonl"
    done = _load_results(results_path)
    tasks = [{"key": trial_key(c, m, t, j), "cable": c, "method": m, "target": t, "trial": j, "checkpoint": ckpt,
              "time_limit": p.time_limit, "tolerance": p.tolerance, "target_motion": p.target_motion}
             for c, m in p.rows for t in range(p.targets) for j in range(p.trials)]
    tasks = _with_settings_keys(tasks)
    _run_tasks(tasks, done, results_path, workers, backend, quiet, "table3")
    md = out / "table3.md"
    md.write_text(table3_markdown([done[t["key"]] for t in tasks if t["key"] in done], p, preset))
    return md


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
    results_path = out / "results.jsonl"
    done = _load_results(results_path)
    tasks = [{"key": trial_key(c, m, t, j), "cable": c, "method": m, "target": t, "trial": j,
              "checkpoint": str(checkpoint), "time_limit": p.time_limit, "tolerance": p.tolerance,
              "target_motion": p.target_motion, "perception": True}
             for c, m in p.rows for t in range(p.targets) for j in range(p.trials)]
    tasks = _with_settings_keys(tasks)
    _run_tasks(tasks, done, results_path, workers, backend, quiet, "table4")
    md = out / "table4.md"
    md.write_text(table3_markdown([done[t["key"]] for t in tasks if t["key"] in done], p, preset, table=4))
    return md


def _load_results(path: Path) -> dict[str, dict[str, Any]]:
    """The journal's finished trials by key. A torn last line (an interrupted write) is dropped with a
    warning, and that trial is redone; a corrupt line elsewhere is an error."""
    import warnings

    from dloshape.errors import DataError

    if not path.exists():
        return {}
    lines = [x for x in path.read_text().splitlines() if x.strip()]
    rows: dict[str, dict[str, Any]] = {}
    for i, line in enumerate(lines):
        try:
            row = json.loads(line)
            if isinstance(row, dict) and "key" not in row:
                continue  # a row of an older journal format: another run's settings, kept apart
            rows[row["key"]] = row
        except (json.JSONDecodeError, KeyError, TypeError):
            if i < len(lines) - 1:
                raise DataError(f"{path}: line {i + 1} is not a journal entry; move the file away to start "
                                "afresh") from None
            warnings.warn(f"{path}: dropped a torn last entry (an interrupted write); that trial is redone",
                          stacklevel=2)
            path.write_text("".join(x + "\n" for x in lines[:-1]))
    return rows


def _run_tasks(tasks: list[dict[str, Any]], done: dict[str, dict[str, Any]], results_path: Path, workers: int,
               backend: str, quiet: bool, label: str) -> None:
    """Run the tasks not in ``done``, appending each result to ``results_path`` as it finishes."""
    from tqdm import tqdm

    todo = [t for t in tasks if t["key"] not in done]
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="trial", desc=label, disable=quiet)

    def keep(row: dict[str, Any]) -> None:
        with results_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        done[row["key"]] = row
        bar.update(1)

    try:
        run_jobs(_run_one, todo, keep, workers=workers, backend=backend, in_flight=1)
    finally:
        bar.close()


def table3_markdown(rows: list[dict[str, Any]], preset: Table3Preset, name: str, table: int = 3) -> str:
    """Achieved targets, success rate, mean error and time of successful trials, beside the paper's
    (Table III, or Table IV with ``table=4``)."""
    paper_table, paper_targets, paper_trials = (PAPER_TABLE3, 10, 30) if table == 3 else (PAPER_TABLE4, 5, 15)
    lines = ["| cable | method | achieved targets | success rate | error [m] | time [s] |", "|---|---|---|---|---|---|"]
    for cable, method in preset.rows:
        mine = [r for r in rows if r["cable"] == cable and r["method"] == method]
        ok = [r for r in mine if r["success"]]
        achieved = len({r["target"] for r in ok})
        paper = paper_table[(cable, method)]
        err = f"{np.mean([r['final_error_m'] for r in ok]):.4f}" if ok else "—"
        tim = f"{np.mean([r['time_s'] for r in ok]):.2f}" if ok else "—"
        lines.append(f"| {cable} | {method} | {achieved}/{preset.targets} ({paper[0]}/{paper_targets}) | "
                     f"{len(ok)}/{len(mine)} ({paper[1]}/{paper_trials}) | {err} ({paper[2]:.4f}) | {tim} "
                     f"({paper[3]:.2f}) |")
    failures: dict[str, int] = {}
    for r in rows:
        if r["failure"]:
            failures[r["failure"]] = failures.get(r["failure"], 0) + 1
    title = ("Table III, reproduced" if table == 3 else
             "Table IV's protocol in the simulator, perception in the loop (paper: real world)")
    return (f"# {title} ({name} preset: {preset.targets} targets x {preset.trials} trials, "
            f"T = {preset.time_limit:g} s, e = {100 * preset.tolerance:g} cm)\n\nEach cell: ours (paper). Error and "
            "time are means over successful trials.\n\n" + "\n".join(lines)
            + f"\n\nFailures: {json.dumps(failures) if failures else 'none'}\n")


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
    results_path = out / "results.jsonl"
    done = _load_results(results_path)
    tasks = [{"key": f"{trial_key(c, 'mpc+ol+i', t, j)}|{method}", "cable": c, "method": "mpc+ol+i", "target": t,
              "trial": j, "interpolation": method, "checkpoint": ckpt, "time_limit": p.time_limit,
              "tolerance": p.tolerance}
             for c in cables for method in methods for t in range(p.targets) for j in range(p.trials)]
    tasks = _with_settings_keys(tasks)
    _run_tasks(tasks, done, results_path, workers, backend, quiet, "interpolation")
    lines += ["", "| cable | interpolation | success rate | error [m] | time [s] |", "|---|---|---|---|---|"]
    for c in cables:
        for method in methods:
            mine = [done[t["key"]] for t in tasks if t["key"] in done and t["cable"] == c
                    and t["interpolation"] == method]
            ok = [r for r in mine if r["success"]]
            err = f"{np.mean([r['final_error_m'] for r in ok]):.4f}" if ok else "—"
            tim = f"{np.mean([r['time_s'] for r in ok]):.2f}" if ok else "—"
            lines.append(f"| {c} | {method} | {len(ok)}/{len(mine)} | {err} | {tim} |")
    md = out / "interpolation.md"
    md.write_text(f"# Interpolation: index-based (Eq. 8) vs arc-length ({preset} preset)\n\n" + "\n".join(lines)
                  + "\n")
    return md
