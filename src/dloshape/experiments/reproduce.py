"""``dloshape reproduce table1|table2``: collect (or reuse) data, train, evaluate, and write a
Markdown table beside the paper's numbers plus a plot. Every step is resumable: data collection
and training resume from their files, and evaluated rows are kept in ``results.jsonl``.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from pathlib import Path
from typing import Any

from dloshape.data.collect import CollectConfig, collect
from dloshape.evaluate import evaluate
from dloshape.experiments.presets import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    TABLE1_PRESETS,
    TABLE2_PRESETS,
    Row,
    Table1Preset,
    Table2Preset,
    pick,
)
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
    """Digest of what changes a row besides its name: the preset, the physics version, the training presets.

    Fields added since a journal was written are left out while they hold their defaults (a row's
    seed 0, no early stopping, the training presets' new settings), and the baseline rows are left
    out (they have their own stamp, :func:`_baseline_stamp`): rows made before stay valid.
    """
    from dloshape.sim.scene import PHYSICS_VERSION

    settings = {"preset": _settings(preset), "physics_version": PHYSICS_VERSION,
                "training": {k: _settings(v) for k, v in PRESETS.items()}}
    return _digest(settings)


# Fields whose default reproduces what the stamp held before they existed.
_NEW_DEFAULTS = {"seed": 0, "patience": None, "rollout_loss": 1, "min_delta": 0.01}


def _settings(obj: object) -> Any:
    """``obj`` as plain data for a stamp: dataclasses as dicts, less what :func:`_left_out`; tuples and
    lists item by item."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _settings(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not _left_out(obj, f.name, getattr(obj, f.name))}
    if isinstance(obj, (tuple, list)):
        return [_settings(v) for v in obj]
    return obj


def _left_out(obj: object, name: str, value: object) -> bool:
    if name == "baselines":
        return True
    if name == "seed":  # a training preset's seed was always stamped, a row's is new
        return isinstance(obj, Row) and value == 0
    return name in _NEW_DEFAULTS and value == _NEW_DEFAULTS[name]


def _digest(settings: Any) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _baseline_stamp(episodes: int, horizons: tuple[int, ...]) -> str:
    """Digest of what changes a baseline row: the data (size, physics), the horizons and the ridge penalty."""
    from dloshape.models.baselines import RIDGE_ALPHA
    from dloshape.sim.scene import PHYSICS_VERSION

    return _digest({"episodes": episodes, "horizons": list(horizons), "physics_version": PHYSICS_VERSION,
                    "ridge_alpha": RIDGE_ALPHA, "kind": "baseline"})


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
    """Run Table I (the preset's models, then its baselines); returns the Markdown file written."""
    p = pick(TABLE1_PRESETS, preset)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data" / "original.h5"
    _log(f"table1 [{preset}]: data {data} ({p.episodes} episodes)", quiet)
    collect(CollectConfig(cable=CABLES["original"], episodes=p.episodes), data, workers=workers, progress=not quiet)
    results_path = out / "results.jsonl"
    stamp = _stamp(p)
    done = _results(results_path, stamp)
    for row in p.rows:  # one model at a time, each kept in the journal once evaluated: resumable row by row
        if row.name in done:
            continue
        epochs = p.epochs_timeseries if row.model == "timeseries" else p.epochs_chain
        config = dataclasses.replace(PRESETS[p.training], epochs=epochs, seed=row.seed, patience=p.patience)
        ckpt = out / "runs" / f"{row.name}.pt"
        _log(f"table1: training {row.name} for {epochs} epochs"
             + (f" (early stopping, patience {p.patience})" if p.patience else ""), quiet)
        trained = train(data, ModelSpec(row.model, row.state, row.history), config, ckpt, progress=not quiet)
        result = evaluate(data, ckpt, list(p.horizons))
        entry = {"name": row.name, "model": row.model, "state": row.state, "history": row.history, "seed": row.seed,
                 "epochs": epochs, "epochs_run": trained.resumed_from + trained.epochs_run,
                 "stopped_early": trained.stopped_early, **result.to_dict()}
        _append(results_path, entry, stamp)
        done[row.name] = entry
    done.update(_table1_baselines(p, data, results_path, quiet))
    md = out / "table1.md"
    md.write_text(table1_markdown(done, p.rows, preset, p.episodes, baselines=baseline_rows(p.baselines),
                                  patience=p.patience))
    _plot_table1(done, p.rows, out / "table1_rmse.png")
    return md


def baseline_rows(baselines: tuple[tuple[str, int | None], ...]) -> tuple[tuple[str, str, int], ...]:
    """(row name, baseline, m) of each baseline (m: its own least history where none is given)."""
    from dloshape.evaluate import baseline_row_name
    from dloshape.models.baselines import baseline_spec

    return tuple((baseline_row_name(name, m), name, baseline_spec(name, history=m).history) for name, m in baselines)


def _table1_baselines(p: Table1Preset, data: Path, results_path: Path, quiet: bool) -> dict[str, dict[str, Any]]:
    """The preset's baseline rows: fitted on the training episodes, scored as the models (journaled)."""
    from dloshape.evaluate import evaluate_baselines

    stamp = _baseline_stamp(p.episodes, p.horizons)
    done = _results(results_path, stamp)
    todo = [(name, m) for (row, name, _), (_, m) in zip(baseline_rows(p.baselines), p.baselines, strict=True)
            if row not in done]
    if todo:
        _log(f"table1: fitting and scoring the baselines {', '.join(n for n, _ in todo)}", quiet)
        for row, result in evaluate_baselines(data, list(p.horizons), which=todo).items():
            entry = {"name": row, "model": row, "state": "pos", "baseline": True, **result.to_dict()}
            _append(results_path, entry, stamp)
            done[row] = entry
    return done


def table1_markdown(results: dict[str, dict[str, Any]], rows: tuple[Row, ...], preset: str, episodes: int,
                    baselines: tuple[tuple[str, str, int], ...] = (), patience: int | None = None) -> str:
    """Our Table I beside the paper's, one line per model (mean ± standard deviation over its seeds),
    then one per baseline ``(row name, baseline, m)``, and what the rows say against the baselines."""
    head = ("| model | state | m | RMSE h=1 [cm] | h=2 | h=5 | h=10 | latency [ms] | params [M] | FLOPs [M] |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    groups: dict[tuple[str, str, int], list[Row]] = {}
    for row in rows:
        groups.setdefault(row.key, []).append(row)
    lines, means = [], {}
    for key, members in groups.items():
        finished = [results[r.name] for r in members if r.name in results]
        paper = PAPER_TABLE1[key]
        state = "Type 1" if key[1] == "pos-vel" else "Type 2"
        if not finished:
            ours = ["—"] * 7
        else:
            cols = [[float(r["rmse_cm"][h]) for r in finished] for h in ("1", "2", "5", "10")]
            means[key] = [statistics.fmean(c) for c in cols]
            ours = [_spread(c) for c in cols] + [
                f"{statistics.fmean(float(r['latency_ms']) for r in finished):.2f}",
                f"{finished[0]['params'] / 1e6:.2f}", f"{finished[0]['flops_per_sample'] / 1e6:.1f}"]
        cells = [f"{o} ({p:g})" for o, p in zip(ours, paper, strict=True)]
        seeds = f" ({len(finished)} of {len(members)} seeds)" if len(members) > 1 else ""
        lines.append(f"| {key[0]} | {state} | {key[2]}{seeds} | " + " | ".join(cells) + " |")
    base_means = {}
    for name, baseline, m in baselines:
        r = results.get(name)
        if r is None:
            lines.append(f"| {baseline} | Type 2 | {m} | " + " | ".join(["—"] * 7) + " |")
            continue
        rm = r["rmse_cm"]
        base_means[name] = [float(rm[h]) for h in ("1", "2", "5", "10")]
        lines.append(f"| {baseline} | Type 2 | {m} | " + " | ".join(
            [f"{v:.2f}" for v in base_means[name]] + [f"{r['latency_ms']:.2f}", f"{r['params'] / 1e6:.2f}",
                                                       f"{r['flops_per_sample'] / 1e6:.1f}"]) + " |")
    notes = ["Each cell: ours (paper). RMSE: recursive rollout on the validation episodes (see docs); latency: "
             "batch 1 on this machine's CPU (the paper's: RTX 3070 GPU). Baselines (no paper numbers): fitted on "
             "the training episodes of the same file and scored on the same validation episodes, each on the "
             "windows of its own history, as the models are; the ridge model sees a model's inputs at its m."]
    if any(len(m) > 1 for m in groups.values()):
        notes.append("A model with several seeds: mean ± standard deviation over its finished seeds.")
    if patience is not None:
        stopped = [f"{name} {r['epochs_run']}" for name, r in results.items() if "epochs_run" in r]
        notes.append(f"Every model under one rule: stop once the validation RMSE at h = 1 has not improved by 1 % on "
                     f"its best for {patience} epochs in a row (the epochs a cap). Epochs run: "
                     + (", ".join(stopped) or "none yet") + ".")
    notes.extend(_against_baselines(means, base_means))
    return (f"# Table I, reproduced ({preset} preset, {episodes} episodes)\n\n" + "\n\n".join(notes) + "\n\n"
            + head + "\n".join(lines) + "\n")


def _spread(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.2f}"
    return f"{statistics.fmean(values):.2f} ± {statistics.stdev(values):.2f}"


def _against_baselines(models: dict[tuple[str, str, int], list[float]], baselines: dict[str, list[float]]) -> list[str]:
    """Sentences, computed from the rows: which models beat persistence and the best baseline, at which h."""
    if not models or not baselines:
        return []
    horizons = ("1", "2", "5", "10")
    out = []
    if "persistence" in baselines:
        worse = [f"{k[0]} {'Type 1' if k[1] == 'pos-vel' else 'Type 2'} m={k[2]}" for k, v in models.items()
                 if any(a >= b for a, b in zip(v, baselines["persistence"], strict=True))]
        out.append(f"{len(models) - len(worse)} of {len(models)} models beat persistence (\"no motion\") at every "
                   "horizon" + (f"; not at every horizon: {', '.join(worse)}." if worse else "."))
    best = [min(baselines, key=lambda n, i=i: baselines[n][i]) for i in range(len(horizons))]  # type: ignore[misc]
    beat = [sum(v[i] < baselines[best[i]][i] for v in models.values()) for i in range(len(horizons))]
    out.append("The best baseline at " + ", ".join(
        f"h = {h}: {best[i]} ({baselines[best[i]][i]:.2f} cm; {beat[i]} of {len(models)} models below it)"
        for i, h in enumerate(horizons)) + ".")
    return out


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
    done.update(_table2_baselines(p, out, results_path))
    md = out / "table2.md"
    md.write_text(table2_markdown(done, p.nodes, preset, p.episodes, history=p.history))
    return md


# Table II's baselines: persistence, and the ridge model at the models' history.
TABLE2_BASELINES = ("persistence", "ridge")


def _table2_baselines(p: Table2Preset, out: Path, results_path: Path) -> dict[str, dict[str, Any]]:
    """Persistence and the ridge model (m = the preset's) at h = 1 on each n's data (journaled)."""
    from dloshape.evaluate import evaluate_baselines

    stamp = _baseline_stamp(p.episodes, (1,))
    done = _results(results_path, stamp)
    for n in p.nodes:
        data = out / "data" / f"original_n{n}.h5"
        which = [(b, p.history if b == "ridge" else None) for b in TABLE2_BASELINES if f"{b}_n{n}" not in done]
        if not which or not data.exists():
            continue
        scored = evaluate_baselines(data, [1], state=p.state, which=which, timing=False).values()
        for (baseline, _), result in zip(which, scored, strict=True):  # in the order of ``which``
            name = f"{baseline}_n{n}"
            entry = {"name": name, "nodes": n, "baseline": True, **result.to_dict()}
            _append(results_path, entry, stamp)
            done[name] = entry
    return done


def table2_markdown(results: dict[str, dict[str, Any]], nodes: tuple[int, ...], preset: str, episodes: int,
                    history: int = 5) -> str:
    """Our Table II beside the paper's, and the baselines on the same data (no paper numbers)."""
    def cell(name: str) -> str:
        return f"{results[name]['rmse_cm']['1']:.3f}" if name in results else "—"

    ours = [cell(f"n{n}") for n in nodes]
    lines = ["| RMSE [cm] | " + " | ".join(f"{o} ({PAPER_TABLE2.get(n, float('nan')):g})"
                                          for o, n in zip(ours, nodes, strict=True)) + " |"]
    labels = {"persistence": "persistence", "ridge": f"ridge, m = {history}"}
    for b in TABLE2_BASELINES:
        if any(f"{b}_n{n}" in results for n in nodes):
            lines.append(f"| {labels[b]} | " + " | ".join(cell(f"{b}_n{n}") for n in nodes) + " |")
    return (f"# Table II, reproduced ({preset} preset, {episodes} episodes per n)\n\n"
            f"Position RMSE at h = 1 of the time-series model (Type 2, m = {history}): ours (paper); below it the "
            "baselines fitted on the training episodes of each n's data and scored on its validation episodes.\n\n"
            "| n | " + " | ".join(str(n) for n in nodes) + " |\n|---|" + "---|" * len(nodes) + "\n"
            + "\n".join(lines) + "\n")
