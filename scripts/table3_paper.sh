#!/usr/bin/env bash
# Table III under the paper's protocol: targets are settled frames of held-out episodes of each
# cable's dataset, so each cable needs one (data/original.h5 from scripts/make_pretrained.sh, 1000
# episodes; 300 for the others, about 2.5 minutes each on 2 cores), then the campaign (about 25
# minutes on 2 cores). The canonical run (the default --out) publishes into docs/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
for cable in original heavier longer shorter more_nodes less_nodes; do
  [ -f "data/$cable.h5" ] || $BIN/dloshape collect --cable "$cable" --episodes 300 --workers 2 --out "data/$cable.h5"
done
$BIN/dloshape reproduce table3 --preset paper
