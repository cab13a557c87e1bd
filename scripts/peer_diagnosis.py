"""Why DE-MPC loses under the peer protocol: re-run the MPC trials that reached e but did not hold it.

The `peer` campaign's MPC trials mostly fail the same way: the error gets below 1.8 cm and does not
stay there for 1 s. This re-runs the first N of them (from the campaign's journal) as they ran and
with one change at a time:

- `DE x4`: population 64 and 20 generations instead of 32 and 10 (four times the samples per step):
  if the misses come from DE's sampling noise near the optimum, this should help;
- `H 10`: a horizon of 10 steps (0.5 s) instead of 5 (0.25 s): if they come from the MPC not
  seeing the ringing its own motion excites (f1 1.6 Hz, a 0.6 s period), this should help.

Usage (about 1, 4 and 2 minutes of one core per trial for the three variants, the MPC in bf16 as
in the campaign):

    python scripts/peer_diagnosis.py --journal runs/table3-peer/results.jsonl --trials 6 \\
        --out runs/peer-diagnosis --results docs/results
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from dloshape.experiments.presets import Table3Preset


def main() -> None:
    from dloshape.control.differential_evolution import DEConfig
    from dloshape.control.loop import Method
    from dloshape.experiments.harness import run_shape_trial
    from dloshape.experiments.presets import TABLE3_PRESETS, cable_named
    from dloshape.experiments.targets import make_target
    from dloshape.jobs import Journal
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint
    from dloshape.results import publish
    from dloshape.runtime import torch_threads

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--journal", default="runs/table3-peer/results.jsonl")
    parser.add_argument("--trials", type=int, default=6, help="how many reached-but-not-held MPC trials")
    parser.add_argument("--out", default="runs/peer-diagnosis")
    parser.add_argument("--results", help="also publish into this folder (docs/results)")
    args = parser.parse_args()

    preset = TABLE3_PRESETS["peer"]
    rows = list(Journal(args.journal).load().values())
    current = _current_keys(rows, preset)  # the journal may also hold trials of earlier settings
    picked = sorted({(r["cable"], r["target"], r["trial"]) for r in rows
                     if r["key"] in current and r["method"] == "mpc" and r["failure"] == "timeout"
                     and r.get("time_to_threshold_s") is not None})[: args.trials]
    base = dataclasses.replace(preset.protocol, method=Method.parse("mpc"))
    variants = {
        "as run": base,
        "DE x4": dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, de=DEConfig(population=64,
                                                                                        generations=20))),
        "H 10": dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, horizon=10)),
    }
    model = load_model(default_checkpoint())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    journal = Journal(out / "results.jsonl")
    done = {(r["variant"], r["cable"], r["target"], r["trial"]): r for r in journal.load().values()}
    with torch_threads(1):
        for cable_name, target, trial in picked:
            cable = cable_named(cable_name)
            made = make_target(cable, target, motion_seconds=preset.target_motion)
            for name, config in variants.items():
                if (name, cable_name, target, trial) in done:
                    continue
                run = run_shape_trial(model, cable, made.positions, config, start=trial, log=lambda _s: None)
                res = run.result
                errors = np.asarray(res.errors)
                first = res.time_to_threshold_s
                k0 = 0 if first is None else round(first / run.control_period)
                below = float(np.mean(errors[k0:] < config.tolerance)) if first is not None else 0.0
                record = {"key": f"{name}|{cable_name}|{target}|{trial}", "variant": name, "cable": cable_name,
                          "target": target, "trial": trial,
                          "success": res.success, "failure": res.failure, "final_error_m": res.final_error_m,
                          "time_to_threshold_s": first, "share_below_after_first": below,
                          "last_5s_error_std_m": float(errors[-int(5 / run.control_period):].std()),
                          "mpc_step_ms_mean": res.mpc_step_ms_mean}
                journal.append(record)
                done[(name, cable_name, target, trial)] = record
                print(name, cable_name, target, trial, res.success, res.failure, f"{100 * res.final_error_m:.2f} cm")
    lines = ["# Why DE-MPC loses under `peer`: the reached-but-not-held trials re-run", "",
             f"The first {len(picked)} MPC trials of the `peer` campaign (original cable) that got below "
             "e = 1.8 cm and did not hold it for 1 s, each re-run as it ran and with one change "
             "(`scripts/peer_diagnosis.py`; the MPC's model in bf16, as in the campaign).", "",
             "| variant | held 1 s | final error [cm], median | share of the time below e after first reaching it "
             "| error std over the last 5 s [cm], median | compute per step [ms] |", "|---|---|---|---|---|---|"]
    for name in variants:
        rs = [done[(name, *p)] for p in picked if (name, *p) in done]
        if not rs:
            continue
        lines.append(f"| {name} | {sum(r['success'] for r in rs)}/{len(rs)} | "
                     f"{100 * np.median([r['final_error_m'] for r in rs]):.2f} | "
                     f"{100 * np.mean([r['share_below_after_first'] for r in rs]):.0f} % | "
                     f"{100 * np.median([r['last_5s_error_std_m'] for r in rs]):.2f} | "
                     f"{np.mean([r['mpc_step_ms_mean'] for r in rs]):.0f} |")
    md = out / "diagnosis.md"
    md.write_text("\n".join(lines) + "\n")
    print(md.read_text())
    if args.results:
        print("published:", publish(md, "peer-diagnosis", args.results))


def _current_keys(rows: list[dict], preset: Table3Preset) -> set[str]:
    """The journal keys the `peer` preset's trials have now (the model, the settings, the kernel)."""
    from dloshape.experiments.campaign import _file_digest, preset_task
    from dloshape.pretrained import default_checkpoint

    ckpt = str(default_checkpoint())
    sha = _file_digest(ckpt)
    return {preset_task(preset, r["cable"], r["method"], r["target"], r["trial"], ckpt).key(sha)
            for r in rows}


if __name__ == "__main__":
    main()
