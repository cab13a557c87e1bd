"""Which roundings move the MPC's decisions? `bench decisions` with the model's arithmetic emulated.

`dloshape bench decisions` finds the AMX bf16 kernel's choice within 1 % of fp32's on about 19 of
20 states, not on all. This script asks where that comes from: a pure-PyTorch bi-LSTM whose
operands can be rounded at each place the kernel rounds them (the weights and the activations of
the input projections, of the recurrences and of the head) to bfloat16, to float16's or any other
number of mantissa bits, or split into two bfloat16 terms (hi + lo, what a two-product "bf16x2"
kernel would compute), accumulation always in fp32. Each variant runs the same MPC (same seeds,
same states) as the fp32 model and is scored as `bench decisions` scores the kernel.

Usage (about a minute of one core per variant and seed offset):

    python scripts/bf16_sensitivity.py --offsets 0 1000 --out runs/bf16-sensitivity --results docs/results
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

# Places an operand is rounded: per layer the input projection's weights (wih) and inputs (xin:
# the normalised [X, U] for layer 0, the layer below's outputs above it), the recurrence's weights
# (whh) and state (h); the head's weights and inputs.
PLACES = ("wih", "xin", "whh", "h")
WEIGHTS, ACTIVATIONS = ("wih", "whh", "headw"), ("xin", "h", "headx")


def rounded(t: torch.Tensor, mode: str) -> torch.Tensor:
    """``t`` as the kernel would see it: ``f`` float32, ``b`` bfloat16 (round to nearest even),
    ``x2`` two bfloat16 terms (hi + lo), ``m<k>`` k explicit mantissa bits (float32's range)."""
    if mode == "f":
        return t
    if mode == "b":
        return t.to(torch.bfloat16).float()
    if mode == "x2":
        hi = t.to(torch.bfloat16).float()
        return hi + (t - hi).to(torch.bfloat16).float()
    if mode.startswith("m"):
        drop = 23 - int(mode[1:])
        i = t.float().contiguous().view(torch.int32)
        i = (i + (1 << (drop - 1)) - 1 + ((i >> drop) & 1)) & ~((1 << drop) - 1)
        return i.view(torch.float32)
    raise ValueError(f"unknown rounding {mode!r}")


def config(default: str = "f", layers: int = 2, **places: str) -> dict[str, str]:
    """Every place at ``default``; keywords override a place (all layers: ``whh``) or one (``whh1``)."""
    cfg = {f"{p}{layer}": default for p in PLACES for layer in range(layers)} | {"headw": default, "headx": default}
    for key, mode in places.items():
        for k in ([f"{key}{layer}" for layer in range(layers)] if key in PLACES else [key]):
            cfg[k] = mode
    return cfg


class RoundingPredictor:
    """The time-series bi-LSTM written out (gates i, f, g, o as PyTorch's), its operands rounded as
    ``cfg`` says; same call as the model. With nothing rounded it is the model to float rounding."""

    def __init__(self, model: Any, cfg: dict[str, str]):
        self.model, self.cfg = model, cfg
        lstm = model.lstm
        self.hidden = lstm.hidden_size
        self.layers = []
        with torch.no_grad():
            for k in range(lstm.num_layers):
                w_ih, w_hh, bias = [], [], []
                for sfx in ("", "_reverse"):
                    w_ih.append(rounded(getattr(lstm, f"weight_ih_l{k}{sfx}").float(), cfg[f"wih{k}"]).t())
                    w_hh.append(rounded(getattr(lstm, f"weight_hh_l{k}{sfx}").float(), cfg[f"whh{k}"]).t())
                    bias.append((getattr(lstm, f"bias_ih_l{k}{sfx}") + getattr(lstm, f"bias_hh_l{k}{sfx}")).float())
                self.layers.append((torch.cat(w_ih, 1), torch.stack(w_hh), torch.cat(bias)))
            # (the kernel rounds the head's weights after scaling them by the state change's std:
            # the same relative rounding, other boundaries)
            self.head_w = rounded(model.head.weight.float(), cfg["headw"]).t()
            self.head_b = model.head.bias.float()

    def refresh(self, head_only: bool = False) -> None:  # the weights are read once
        pass

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        m, spec, hidden = self.model, self.model.spec, self.hidden
        steps, b = spec.history, states.shape[0]
        with torch.no_grad():
            xs = (states - m.state_mean) / m.state_std
            us = (commands[:, :steps] - m.command_mean) / m.command_std
            x = torch.cat([xs.reshape(b, steps, -1), us], -1)
            for k, (w_ih, w_hh, bias) in enumerate(self.layers):
                pre = (rounded(x, self.cfg[f"xin{k}"]) @ w_ih + bias).view(b, steps, 2, 4 * hidden)
                h, c = torch.zeros(2, b, hidden), torch.zeros(2, b, hidden)
                out: list[list[torch.Tensor]] = [[], []]
                for t in range(steps):
                    z = torch.stack([pre[:, t, 0], pre[:, steps - 1 - t, 1]]) + torch.bmm(
                        rounded(h, self.cfg[f"h{k}"]), w_hh)
                    i, f, g, o = z.chunk(4, -1)
                    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
                    h = torch.sigmoid(o) * torch.tanh(c)
                    out[0].append(h[0])
                    out[1].insert(0, h[1])
                x = torch.cat([torch.stack(out[0], 1), torch.stack(out[1], 1)], -1)
            delta = rounded(x.reshape(b, -1), self.cfg["headx"]) @ self.head_w + self.head_b
            return states[:, -1] + delta.view(b, spec.nodes, spec.dim) * m.delta_std + m.delta_mean


VARIANTS = {
    "no rounding (the emulation itself)": config("f"),
    "bfloat16 everywhere (the AMX kernel's arithmetic)": config("b"),
    "bfloat16, the weights kept fp32": config("b", **dict.fromkeys(WEIGHTS, "f")),
    "bfloat16, the activations kept fp32": config("b", **dict.fromkeys(ACTIVATIONS, "f")),
    "only the head in bfloat16": config("f", headw="b", headx="b"),
    "only the recurrent weights in bfloat16": config("f", whh="b"),
    "float16's 10 mantissa bits everywhere": config("m10"),
    "12 mantissa bits everywhere": config("m12"),
    "14 mantissa bits everywhere": config("m14"),
    "two bfloat16 terms everywhere (bf16x2)": config("x2"),
}
KERNEL = "the AMX bf16 kernel (as run)"
CHECKED = "the AMX bf16 kernel, bf16-checked (close comparisons settled in fp32)"


def main() -> None:
    from dloshape.bench import decision_gaps, decision_states, decisions
    from dloshape.control.mpc import ExactCheck
    from dloshape.jobs import Journal
    from dloshape.models import load_model
    from dloshape.models.fast import EagerPredictor, bf16_kernel, make_fast
    from dloshape.pretrained import default_checkpoint
    from dloshape.results import publish
    from dloshape.runtime import torch_threads

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=200)
    parser.add_argument("--offsets", type=int, nargs="+", default=[0],
                        help="DE seed offsets: each is another draw of the same 200 solves")
    parser.add_argument("--out", default="runs/bf16-sensitivity")
    parser.add_argument("--results", help="also publish into this folder (docs/results)")
    args = parser.parse_args()

    model = load_model(default_checkpoint())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    journal = Journal(out / "results.jsonl")
    done = {(r["variant"], r["offset"]): r for r in journal.load().values()}
    names = list(VARIANTS) + ([KERNEL, CHECKED] if bf16_kernel() == "amx" else [])
    with torch_threads(1):
        states = decision_states(model, args.states)
        x, u = torch.randn(4, 5, 24, 3) * 0.1 + model.state_mean, torch.randn(4, 5, 12)
        emulated = RoundingPredictor(model, config("f"))(x, u)
        with torch.no_grad():
            exact = model(x, u)
        assert float((emulated - exact).abs().max()) < 1e-5, "the emulation is not the model"
        for offset in args.offsets:
            reference = None
            for name in names:
                if (name, offset) in done:
                    continue
                if reference is None:
                    reference = decisions(model, EagerPredictor(model), states, seed_offset=offset)
                predictor = (make_fast(model, threads=1, precision="bf16") if name in (KERNEL, CHECKED)
                             else RoundingPredictor(model, VARIANTS[name]))
                check = ExactCheck(make_fast(model, threads=1)) if name == CHECKED else None
                gaps = decision_gaps(reference, decisions(model, predictor, states, seed_offset=offset, check=check))
                record = {"key": f"{name}|{offset}", "variant": name, "offset": offset, "states": len(gaps),
                          "within_1pct": int(np.sum(gaps <= 0.01)), "p95": float(np.percentile(gaps, 95)),
                          "max": float(gaps.max())}
                journal.append(record)
                done[(name, offset)] = record
                print(f"{name:55s} seed +{offset}: {record['within_1pct']}/{record['states']}", flush=True)
    head = " | ".join(f"seeds +{o}" for o in args.offsets)
    lines = ["# Which roundings move the MPC's decisions", "",
             "`bench decisions`' 200 states, the MPC solved with the model's arithmetic emulated "
             "(`scripts/bf16_sensitivity.py`: operands rounded as each row says, fp32 accumulation) "
             "and with the AMX kernel itself (also as `precision bf16-checked` runs it), each choice "
             "scored by the fp32 model against fp32's "
             "choice with the same DE seed. Per seed offset: states within 1 % (of 200), the 95th "
             "percentile and the largest gap.", "",
             f"| operands | {head} |", "|---|" + "---|" * len(args.offsets)]
    for name in names:
        cells = []
        for o in args.offsets:
            r = done.get((name, o))
            cells.append("" if r is None else f"{r['within_1pct']}/{r['states']} "
                         f"(p95 {100 * r['p95']:.2f} %, max {100 * r['max']:.1f} %)")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    md = out / "sensitivity.md"
    md.write_text("\n".join(lines) + "\n")
    print(md.read_text())
    if args.results:
        print("published:", publish(md, "bf16-sensitivity", args.results))


if __name__ == "__main__":
    main()
