"""``dloshape reproduce table3``: closed-loop trials for every (cable, method) row of Table III.

Each trial (cable, method, target k, start j) is independent and deterministic; finished trials
are appended to ``results.jsonl`` as they end, so an interrupted campaign resumes where it
stopped. Trials run in worker processes (one PyTorch thread each) or on Ray.
"""

from __future__ import annotations

import json
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.errors import ConfigError
from dloshape.experiments.presets import PAPER_TABLE3, TABLE3_PRESETS, Table3Preset

__all__ = ["run_table3", "table3_markdown", "trial_key"]


def trial_key(cable: str, method: str, target: int, trial: int) -> str:
    return f"{cable}|{method}|t{target}|s{trial}"


def _run_one(task: dict[str, Any]) -> dict[str, Any]:
    import torch

    from dloshape.control.loop import TrialConfig, run_trial
    from dloshape.experiments.targets import make_target, start_trial
    from dloshape.models import load_model
    from dloshape.sim import CABLES, DualArmCableEnv

    torch.set_num_threads(1)
    cable = CABLES[task["cable"]]
    model = load_model(task["checkpoint"])
    target = make_target(cable, task["target"]).positions
    env = DualArmCableEnv(cable)
    start = start_trial(env, task["trial"])
    config = TrialConfig(method=task["method"], time_limit=task["time_limit"], tolerance=task["tolerance"])
    result = run_trial(env, model, target, config, start=start)
    return {**{k: task[k] for k in ("key", "cable", "method", "target", "trial")}, **result.to_dict()}


def run_table3(preset: str, out: str | Path, checkpoint: str | Path | None = None, workers: int = 2,
               backend: str = "processes", quiet: bool = False) -> Path:
    """Run (or resume) the campaign and write ``table3.md``; returns its path."""
    from tqdm import tqdm

    from dloshape.pretrained import default_checkpoint

    if preset not in TABLE3_PRESETS:
        raise ConfigError(f"preset must be one of {', '.join(TABLE3_PRESETS)}, got {preset!r}")
    p = TABLE3_PRESETS[preset]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = str(checkpoint or default_checkpoint())
    results_path = out / "results.jsonl"
    done = {}
    if results_path.exists():
        done = {r["key"]: r for r in (json.loads(x) for x in results_path.read_text().splitlines() if x.strip())}
    tasks = [{"key": trial_key(c, m, t, j), "cable": c, "method": m, "target": t, "trial": j, "checkpoint": ckpt,
              "time_limit": p.time_limit, "tolerance": p.tolerance}
             for c, m in p.rows for t in range(p.targets) for j in range(p.trials)]
    todo = [t for t in tasks if t["key"] not in done]
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="trial", desc="table3", disable=quiet)

    def keep(row: dict[str, Any]) -> None:
        with results_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        done[row["key"]] = row
        bar.update(1)

    try:
        if backend == "ray":
            import ray

            if not ray.is_initialized():
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            remote = ray.remote(num_cpus=1)(_run_one)
            refs = [remote.remote(t) for t in todo]
            while refs:
                ready, refs = ray.wait(refs, num_returns=1)
                keep(ray.get(ready[0]))
        elif workers <= 1:
            for t in todo:
                keep(_run_one(t))
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
                futures = {pool.submit(_run_one, t) for t in todo}
                while futures:
                    finished, futures = wait(futures, return_when=FIRST_COMPLETED)
                    for f in finished:
                        keep(f.result())
    finally:
        bar.close()
    md = out / "table3.md"
    md.write_text(table3_markdown([done[t["key"]] for t in tasks if t["key"] in done], p, preset))
    return md


def table3_markdown(rows: list[dict[str, Any]], preset: Table3Preset, name: str) -> str:
    """Achieved targets, success rate, mean error and time of successful trials, beside the paper's."""
    lines = ["| cable | method | achieved targets | success rate | error [m] | time [s] |", "|---|---|---|---|---|---|"]
    for cable, method in preset.rows:
        mine = [r for r in rows if r["cable"] == cable and r["method"] == method]
        ok = [r for r in mine if r["success"]]
        achieved = len({r["target"] for r in ok})
        paper = PAPER_TABLE3[(cable, method)]
        err = f"{np.mean([r['final_error_m'] for r in ok]):.4f}" if ok else "—"
        tim = f"{np.mean([r['time_s'] for r in ok]):.2f}" if ok else "—"
        lines.append(f"| {cable} | {method} | {achieved}/{preset.targets} ({paper[0]}/10) | "
                     f"{len(ok)}/{len(mine)} ({paper[1]}/30) | {err} ({paper[2]:.4f}) | {tim} ({paper[3]:.2f}) |")
    failures: dict[str, int] = {}
    for r in rows:
        if r["failure"]:
            failures[r["failure"]] = failures.get(r["failure"], 0) + 1
    return (f"# Table III, reproduced ({name} preset: {preset.targets} targets x {preset.trials} trials, "
            f"T = {preset.time_limit:g} s, e = {100 * preset.tolerance:g} cm)\n\nEach cell: ours (paper). Error and "
            "time are means over successful trials.\n\n" + "\n".join(lines)
            + f"\n\nFailures: {json.dumps(failures) if failures else 'none'}\n")
