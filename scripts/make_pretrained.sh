#!/usr/bin/env bash
# Rebuild the bundled default model and demo target (src/dloshape/pretrained/) from scratch.
# Takes about 12 minutes on a 2-core CPU: 4.5 min to collect, 7 min to train.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
$BIN/dloshape collect --cable original --episodes 1000 --duration 9 --fps 20 --seed 0 --workers 2 --out data/original.h5
$BIN/dloshape train --data data/original.h5 --model timeseries --state pos --history 5 --preset quick --epochs 12 \
  --out runs/default/timeseries_pos_m5.pt
$BIN/python - <<'PY'
import numpy as np, torch
from dloshape.experiments.targets import make_target
from dloshape.models.checkpoint import load_checkpoint
from dloshape.sim import CABLES

payload = load_checkpoint("runs/default/timeseries_pos_m5.pt")
payload.pop("optimizer", None)  # weights, normalisation and metadata only
torch.save(payload, "src/dloshape/pretrained/default.pt")
np.save("src/dloshape/pretrained/demo_target.npy", make_target(CABLES["original"], 0).positions)
PY
