"""``dloshape reproduce table1|table2``: collect (or reuse) data, train, evaluate, and write a
Markdown table beside the paper's numbers plus a plot. Every step is resumable: data collection
and training resume from their files, and evaluated rows are kept in ``results.jsonl``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from dloshape.data.collect import CollectConfig, collect
from dloshape.evaluate import evaluate
from dloshape.experiments.presets import PAPER_TABLE1, PAPER_TABLE2, TABLE1_PRESETS, TABLE2_PRESETS, Row, pick
from dloshape.jobs import Journal
from dloshape.models.base import ModelSpec
from dloshape.sim.cable import CABLES
from dloshape.train import PRESETS, train

__all__ = ["TABLES", "reproduce", "reproduce_table1", "reproduce_table2", "table1_markdown", "table2_markdown"]

TABLES = ("table1", "table2", "table3", "table4", "interpolation", "online", "finetune")
ONLINE_SIZES = {"quick": (200, 3), "paper": (1400, 10)}  # (steps, episodes); the paper's T = 70 s at 20 fps


# Which tables read the options that only some of them take.
_TAKES = {"--checkpoint": ("table3", "table4", "interpolation", "online"), "--cable": ("online",),
          "--data": ("table3",)}


def check_options(table: str, checkpoint: object = None, cable: object = None, data: object = None) -> None:
    """A one-line error for an option ``table`` would ignore (e.g. ``--checkpoint`` for finetune)."""
    from dloshape.errors import ConfigError

    for flag, value in (("--checkpoint", checkpoint), ("--cable", cable), ("--data", data)):
        if value is not None and table in TABLES and table not in _TAKES[flag]:
            raise ConfigError(f"reproduce {table} does not take {flag} (only {', '.join(_TAKES[flag])} do)")


def reproduce(table: str, preset: str, out: str | Path, *, checkpoint: str | Path | None = None, workers: int = 2,
              backend: str = "processes", cable: str | None = None, quiet: bool = False,
              data: str | Path | None = None) -> Path:
    """Run (or resume) one of :data:`TABLES` into ``out``; returns the Markdown file written.

    ``checkpoint``: the model of table3, interpolation and online (default: the bundled one) and of
    table4 (required); ``cable``: the cable online learning is replayed on; ``data``: the folder of
    ``<cable>.h5`` datasets the ``paper`` protocol of table3 draws its targets from (default ``data/``).
    """
    from dloshape.errors import ConfigError

    check_options(table, checkpoint, cable, data)
    if table in ("table3", "table4", "interpolation"):
        from dloshape.experiments.campaign import run_interpolation_comparison, run_table3, run_table4

        if table == "table3":
            return run_table3(preset, out, checkpoint=checkpoint, workers=workers, backend=backend, quiet=quiet,
                              data=data)
        campaign = run_table4 if table == "table4" else run_interpolation_comparison
        return campaign(preset, out, checkpoint=checkpoint, workers=workers, backend=backend, quiet=quiet)
    if table == "online":
        from dloshape.experiments.online_study import online_ablation, write_online_ablation
        from dloshape.pretrained import default_checkpoint

        if preset not in ONLINE_SIZES:
            raise ConfigError(f"online has the presets {', '.join(ONLINE_SIZES)}, not {preset!r}")
        steps, episodes = ONLINE_SIZES[preset]
        result = online_ablation(checkpoint or default_checkpoint(), cable or "shorter", steps=steps, episodes=episodes,
                                 quiet=quiet)
        return write_online_ablation(result, out)
    if table == "finetune":
        from dloshape.experiments.finetune_study import reproduce_finetune

        return reproduce_finetune(preset, out, workers=workers, quiet=quiet)
    if table in ("table1", "table2"):
        run = reproduce_table1 if table == "table1" else reproduce_table2
        return run(preset, out, workers=workers, quiet=quiet)
    raise ConfigError(f"unknown table {table!r}; choose one of {', '.join(TABLES)}")


def _stamp(preset: object) -> str:
    """Digest of what changes a row besides its name: the preset, the physics version, the training presets."""
    import hashlib

    from dloshape.sim.scene import PHYSICS_VERSION

    settings = {"preset": dataclasses.asdict(preset), "physics_version": PHYSICS_VERSION,  # type: ignore[call-overload]
                "training": {k: dataclasses.asdict(v) for k, v in PRESETS.items()}}
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _results(path: Path, stamp: str) -> dict[str, dict[str, Any]]:
    """Evaluated rows made with these settings (``stamp``); rows of other settings stay in the file,
    apart (a :class:`~dloshape.jobs.Journal`)."""
    rows = Journal(path).load()
    return {row["name"]: row for row in rows.values() if row.get("settings") == stamp}


def _append(path: Path, row: dict[str, Any], stamp: str) -> None:
    Journal(path).append({**row, "key": f"{row['name']}|{stamp}", "settings": stamp})


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(message, flush=True)


def reproduce_table1(preset: str, out: str | Path, workers: int = 2, quiet: bool = False) -> Path:
    """Run Table I; returns the Markdown file written."""
    p = pick(TABLE1_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data" / "original.h5"
    _log(f"table1 [{preset}]: data {data} ({p.episodes} episodes)", quiet)
    collect(CollectConfig(cable=CABLES["original"], episodes=p.episodes), data, workers=workers, progress=not quiet)
    results_path = out / "results.jsonl"
    stamp = _stamp(p)
    done = _results(results_path, stamp)
    for row in p.rows:
        if row.name in done:
            continue
        epochs = p.epochs_timeseries if row.model == "timeseries" else p.epochs_chain
        config = dataclasses.replace(PRESETS[p.training], epochs=epochs)
        ckpt = out / "runs" / f"{row.name}.pt"
        _log(f"table1: training {row.name} for {epochs} epochs", quiet)
        train(data, ModelSpec(row.model, row.state, row.history), config, ckpt, progress=not quiet)
        result = evaluate(data, ckpt, list(p.horizons))
        entry = {"name": row.name, "model": row.model, "state": row.state, "history": row.history, "epochs": epochs,
                 **result.to_dict()}
        _append(results_path, entry, stamp)
        done[row.name] = entry
    md = out / "table1.md"
    md.write_text(table1_markdown(done, p.rows, preset, p.episodes))
    _plot_table1(done, p.rows, out / "table1_rmse.png")
    return md


def table1_markdown(results: dict[str, dict[str, Any]], rows: tuple[Row, ...], preset: str, episodes: int) -> str:
    """Our Table I beside the paper's, one line per row."""
    head = ("| model | state | m | RMSE h=1 [cm] | h=2 | h=5 | h=10 | latency [ms] | params [M] | FLOPs [M] |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for row in rows:
        r = results.get(row.name)
        paper = PAPER_TABLE1[(row.model, row.state, row.history)]
        state = "Type 1" if row.state == "pos-vel" else "Type 2"
        if r is None:
            ours = ["—"] * 7
        else:
            rm = r["rmse_cm"]
            ours = [f"{rm['1']:.2f}", f"{rm['2']:.2f}", f"{rm['5']:.2f}", f"{rm['10']:.2f}", f"{r['latency_ms']:.2f}",
                    f"{r['params'] / 1e6:.2f}", f"{r['flops_per_sample'] / 1e6:.1f}"]
        cells = [f"{o} ({p:g})" for o, p in zip(ours, paper, strict=True)]
        lines.append(f"| {row.model} | {state} | {row.history} | " + " | ".join(cells) + " |")
    return (f"# Table I, reproduced ({preset} preset, {episodes} episodes)\n\n"
            "Each cell: ours (paper). RMSE: recursive rollout on the validation episodes (see docs); latency: "
            "batch 1 on this machine's CPU (the paper's: RTX 3070 GPU).\n\n" + head + "\n".join(lines) + "\n")


def _plot_table1(results: dict[str, dict[str, Any]], rows: tuple[Row, ...], path: Path) -> None:
    from matplotlib.figure import Figure  # no pyplot: no global backend, no figure registry

    fig = Figure(figsize=(11, 4))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, state in zip(axes, ("pos-vel", "pos"), strict=True):
        for row in rows:
            r = results.get(row.name)
            if r is None or row.state != state:
                continue
            hs = sorted(int(h) for h in r["rmse_cm"])
            style = "-" if row.model == "timeseries" else "--"
            ax.plot(hs, [r["rmse_cm"][str(h)] for h in hs], style, marker="o", label=f"{row.model} m={row.history}")
        ax.set_title("Type 1 (position + velocity)" if state == "pos-vel" else "Type 2 (position)")
        ax.set_xlabel("rollout horizon h")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("position RMSE [cm]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def reproduce_table2(preset: str, out: str | Path, workers: int = 2, quiet: bool = False) -> Path:
    """Run Table II (prediction error against the number of segments n)."""
    p = pick(TABLE2_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.jsonl"
    stamp = _stamp(p)
    done = _results(results_path, stamp)
    for n in p.nodes:
        name = f"n{n}"
        if name in done:
            continue
        # The same simulated cable (its 12 segments) observed at n nodes: n is the representation.
        cable = dataclasses.replace(CABLES["original"], name=f"original-n{n}", nodes=n, source="custom")
        data = out / "data" / f"original_n{n}.h5"
        _log(f"table2: n = {n}: data {data} ({p.episodes} episodes)", quiet)
        collect(CollectConfig(cable=cable, episodes=p.episodes), data, workers=workers, progress=not quiet)
        ckpt = out / "runs" / f"timeseries_{p.state}_m{p.history}_n{n}.pt"
        train(data, ModelSpec("timeseries", p.state, p.history), dataclasses.replace(PRESETS[p.training],
              epochs=p.epochs), ckpt, progress=not quiet)
        result = evaluate(data, ckpt, [1])
        entry = {"name": name, "nodes": n, **result.to_dict()}
        _append(results_path, entry, stamp)
        done[name] = entry
    md = out / "table2.md"
    md.write_text(table2_markdown(done, p.nodes, preset, p.episodes))
    return md


def table2_markdown(results: dict[str, dict[str, Any]], nodes: tuple[int, ...], preset: str, episodes: int) -> str:
    ours = [f"{results[f'n{n}']['rmse_cm']['1']:.3f}" if f"n{n}" in results else "—" for n in nodes]
    return (f"# Table II, reproduced ({preset} preset, {episodes} episodes per n)\n\n"
            "Position RMSE at h = 1 of the time-series model (Type 2, m = 5): ours (paper).\n\n"
            "| n | " + " | ".join(str(n) for n in nodes) + " |\n|---|" + "---|" * len(nodes) + "\n"
            "| RMSE [cm] | " + " | ".join(f"{o} ({PAPER_TABLE2.get(n, float('nan')):g})"
                                          for o, n in zip(ours, nodes, strict=True)) + " |\n")
