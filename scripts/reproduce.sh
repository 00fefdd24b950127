#!/usr/bin/env bash
# Reproduce every number and figure of docs/results.md (about 1.5 h on 2 cores).
# Training runs are seeded; evaluation seeds (10000+, 30000+) are never used in training.
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:-all}   # train | eval | all

if [ "$STAGE" != eval ]; then
  fourws train --algo ppo --timesteps 1000000 --seed 0 --out runs/ppo-seed0
  fourws train --algo a2c --timesteps 300000 --seed 0 --out runs/a2c-seed0
  fourws train --algo sac --timesteps 30000 --seed 0 --out runs/sac-seed0
  fourws train --algo td3 --timesteps 30000 --seed 0 --out runs/td3-seed0
  fourws train --env fourws/RowTracking-v0 --algo ppo --timesteps 150000 --seed 0 --out runs/ppo-row-seed0
  fourws eval --policy runs/ppo-seed0 --episodes 420 --seed 10000 --out runs/ppo-seed0/eval
  fourws ship runs/ppo-seed0 --name ppo_croprownav --eval runs/ppo-seed0/eval/results.json
  fourws ship runs/ppo-row-seed0 --name ppo_rowtracking
fi

if [ "$STAGE" != train ]; then
  E="fourws eval --episodes 420 --seed 10000"
  for layout in potato potato_large maize basil; do
    for camera in geometric image; do
      $E --policy default --layout $layout --camera $camera --out runs/eval/ppo-$layout-$camera
    done
    $E --policy pd --layout $layout --camera geometric --out runs/eval/pd-$layout-geometric
  done
  $E --policy pd --camera image --out runs/eval/pd-potato-image
  $E --policy random --out runs/eval/random-potato-geometric
  for algo in a2c sac td3; do
    $E --policy runs/$algo-seed0 --out runs/eval/$algo-potato-geometric
  done
  fourws curves runs/ppo-seed0 runs/a2c-seed0 runs/sac-seed0 runs/td3-seed0 --window 50 --logx --out docs/img/curves.png
  fourws track-row --iterations 500 --out docs/img/track_row.png
  fourws track-row --policy p --iterations 500 --out runs/eval/track_row_p.png
  fourws compare-skid --out docs/img/compare_skid.png
  fourws demo --out docs/img/demo.png
fi
