#!/usr/bin/env bash
# The 5 fps model of the real cables (n = 7) for the paper's 5 Hz perception-in-the-loop setting,
# and Table IV's protocol in the simulator with it. About 8 minutes to make the model on a 2-core
# CPU (3.5 min to collect, 4 min to train) and 15-20 minutes for the paper preset of table4, whose
# canonical run (the default --out, runs/table4-<preset>) publishes into docs/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
$BIN/dloshape collect --cable real_original --episodes 1000 --duration 9 --fps 5 --seed 0 --workers 2 \
  --out data/real_original_5fps.h5
# The paper's real-world architecture: 3 layers of 128 units, m = 5, positions only.
$BIN/dloshape train --data data/real_original_5fps.h5 --model timeseries --state pos --history 5 --layers 3 \
  --hidden 128 --preset quick --epochs 30 --out runs/real5/timeseries_pos_m5.pt
$BIN/dloshape evaluate --data data/real_original_5fps.h5 --checkpoint runs/real5/timeseries_pos_m5.pt \
  --horizons 1 2 5 10
$BIN/dloshape reproduce table4 --preset "${1:-quick}" --checkpoint runs/real5/timeseries_pos_m5.pt
