"""``dloshape reproduce finetune``: does a model trained in simulation on another hose help on the real one?

The simulator stands in for real data (issue 14): a model is trained on many episodes of one
cable (the *source*, ``real_lighter``: 1000 episodes at 5 fps, n = 7) and fine-tuned on as many
episodes of another as the paper collected on the real cell (the *target*, ``real_original``: 160
training episodes at 5 fps), with ``dloshape train --init``. It is compared with the same
architecture trained from scratch on the same 160 episodes for the same number of epochs, and with
the source model used as it is. Reported: rollout RMSE at h = 1, 2, 5, 10 on the target's held-out
episodes (the split every model of the study trains with), and closed-loop success in Table IV's
protocol (``reproduce table4``: perception in the loop, at 5 Hz). Every step resumes from its files.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dloshape.data.collect import CollectConfig, collect
from dloshape.evaluate import evaluate
from dloshape.experiments.presets import pick
from dloshape.models.base import ModelSpec
from dloshape.sim.cable import CABLES
from dloshape.train import PRESETS, train

__all__ = ["FINETUNE_PRESETS", "FinetunePreset", "finetune_markdown", "reproduce_finetune"]

HORIZONS = (1, 2, 5, 10)
MODELS = ("source", "finetuned", "scratch")


@dataclass(frozen=True)
class FinetunePreset:
    """Sizes of the study.

    Attributes:
        source_episodes: Episodes of the source cable the source model trains on.
        target_episodes: Episodes of the target cable; 30 % are held out, the rest (160 for 229)
            are what fine-tuning and the scratch model train on.
        source_epochs: Epochs of the source model.
        target_epochs: Epochs of fine-tuning and of the scratch model (the same budget).
        table4: The ``reproduce table4`` preset each model then runs (``None``: none).
    """

    source_episodes: int
    target_episodes: int
    source_epochs: int
    target_epochs: int
    table4: str | None = "quick"
    source: str = "real_lighter"
    target: str = "real_original"
    fps: float = 5.0


FINETUNE_PRESETS = {
    # About 40 minutes on 2 cores: the sizes (1000 source episodes, 160 target training
    # episodes) with the quick training preset's learning rate, and table4's quick preset.
    "quick": FinetunePreset(source_episodes=1000, target_episodes=229, source_epochs=30, target_epochs=30),
    # Table IV's full protocol for every model.
    "paper": FinetunePreset(source_episodes=1000, target_episodes=229, source_epochs=30, target_epochs=30,
                            table4="paper"),
}

# The paper's real-world architecture (as scripts/make_real_model.sh): 3 layers of 128, m = 5, positions.
SPEC = ModelSpec("timeseries", "pos", 5, hidden=128, layers=3)


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(message, flush=True)


def reproduce_finetune(preset: str, out: str | Path, workers: int = 2, quiet: bool = False) -> Path:
    """Run (or resume) the study into ``out``; returns the Markdown file written."""
    p = pick(FINETUNE_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    source_data = out / "data" / f"{p.source}_{p.fps:g}fps.h5"
    # Another seed than the source's: no episode of the target shares the source's random motion.
    target_data = out / "data" / f"{p.target}_{p.fps:g}fps.h5"
    for cable, episodes, seed, path in ((p.source, p.source_episodes, 0, source_data),
                                        (p.target, p.target_episodes, 1, target_data)):
        _log(f"finetune: data {path} ({episodes} episodes of {cable} at {p.fps:g} fps)", quiet)
        collect(CollectConfig(cable=CABLES[cable], episodes=episodes, fps=p.fps, seed=seed), path, workers=workers,
                progress=not quiet)
    quick = PRESETS["quick"]
    runs = out / "runs"
    checkpoints = {name: runs / f"{name}.pt" for name in MODELS}
    steps = (("source", source_data, dataclasses.replace(quick, epochs=p.source_epochs)),
             ("finetuned", target_data, dataclasses.replace(quick, epochs=p.target_epochs,
                                                           init=str(checkpoints["source"]))),
             ("scratch", target_data, dataclasses.replace(quick, epochs=p.target_epochs)))
    for name, data, config in steps:
        _log(f"finetune: training {name} on {data.name} for {config.epochs} epochs", quiet)
        train(data, SPEC, config, checkpoints[name], progress=not quiet)
    results: dict[str, dict[str, Any]] = {}
    for name in MODELS:
        rmse = evaluate(target_data, checkpoints[name], list(HORIZONS), timing=False).rmse_cm
        results[name] = {"rmse_cm": {str(h): float(rmse[h]) for h in HORIZONS}}
    if p.table4 is not None:
        from dloshape.experiments.campaign import run_table4

        for name in MODELS:
            _log(f"finetune: table4 [{p.table4}] with the {name} model", quiet)
            md = run_table4(p.table4, out / f"table4-{name}", checkpoint=checkpoints[name], workers=workers,
                            quiet=quiet)
            results[name]["table4"] = _table4_counts(md.parent / "summary.json")
    (out / "results.json").write_text(json.dumps(results, indent=1))
    md_path = out / "finetune.md"
    md_path.write_text(finetune_markdown(results, p, preset))
    return md_path


def _table4_counts(path: Path) -> dict[str, Any]:
    """Successes and trials per row of a table4 campaign, and in all (its ``summary.json``: the
    trials of that run's settings only)."""
    counts: dict[str, Any] = json.loads(path.read_text())
    return counts


def finetune_markdown(results: dict[str, dict[str, Any]], p: FinetunePreset, preset: str) -> str:
    target_train = p.target_episodes - round(0.3 * p.target_episodes)
    labels = {"source": f"trained on {p.source} only ({p.source_episodes} episodes), used as it is",
              "finetuned": f"the source model fine-tuned on {target_train} episodes of {p.target} (all layers)",
              "scratch": f"trained from scratch on the same {target_train} episodes"}
    lines = [f"# Sim-to-real stand-in: fine-tuning against training from scratch ({preset} preset)", "",
             f"Source: {p.source}, {p.source_episodes} episodes x 9 s at {p.fps:g} fps, {p.source_epochs} epochs. "
             f"Target: {p.target}, {target_train} training episodes (the paper's real-cell count) and "
             f"{p.target_episodes - target_train} held out; fine-tuning and scratch get {p.target_epochs} epochs each. "
             f"Model: {SPEC.model}, {SPEC.state}, m = {SPEC.history}, {SPEC.layers} x {SPEC.hidden}. "
             "The simulator stands in for the real cell on both sides.", "",
             "| model | RMSE h=1 [cm] | h=2 | h=5 | h=10 | table4 successes |", "|---|---|---|---|---|---|"]
    for name in MODELS:
        r = results[name]
        rmse = " | ".join(f"{r['rmse_cm'][str(h)]:.2f}" for h in HORIZONS)
        t4 = r.get("table4")
        success = f"{t4['successes']}/{t4['trials']}" if t4 else "—"
        lines.append(f"| {name}: {labels[name]} | {rmse} | {success} |")
    if any("table4" in r for r in results.values()):
        lines += ["", f"Table IV's protocol in the simulator ({p.table4} preset, perception in the loop, 5 Hz), "
                  "successes per row:", "", "| row | " + " | ".join(MODELS) + " |", "|---|" + "---|" * len(MODELS)]
        names = sorted({row for r in results.values() for row in r.get("table4", {}).get("rows", {})})
        for row in names:
            cells = []
            for name in MODELS:
                counts = results[name].get("table4", {}).get("rows", {}).get(row)
                cells.append(f"{counts[0]}/{counts[1]}" if counts else "—")
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
