#!/usr/bin/env bash
# Reproduce the CropRowNav-v3 numbers of docs/results.md (section 8) and docs/conditions.md
# ("Errors in runs").
# Calibration: examples/camera_error_model.py measures how the image detector's errors follow one
# another on CropRowNav-v1 episodes from seed 60000 (IMAGE_MATCHED_RUNS was fixed from them before
# any v3 training), and checks v2's and v3's cameras on the same paths.
# Training: three seeded PPO runs with the shipped hyperparameters (v3 has v1's section of
# fourws/rl/hyperparams/ppo.yml); the one with the best safe success on 420 validation episodes
# (seeds 50000-50419) is shipped as ppo_croprownav_v3. Evaluation: 420 episodes on seeds
# 10000-10419. Image mode is v2's (the error model is the geometric cameras'), so the image rows
# of the PD follower and of the v2 policies in section 7 hold for v3 as they are.
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:-all}   # train | eval | all
ENV=fourws/CropRowNav-v3
SEEDS="0 1 2"

if [ "$STAGE" != eval ]; then
  for sensor in image v2 v3; do
    python examples/camera_error_model.py --sensor $sensor > runs/camera_error_model_$sensor.txt
  done
  for seed in $SEEDS; do
    fourws train --env $ENV --seed "$seed" --eval-every 100000 --eval-episodes 100 --out runs/v3-seed"$seed"
    # Model selection on validation episodes only; trusted: our own runs' VecNormalize pickles.
    fourws eval --env $ENV --policy runs/v3-seed"$seed" --trust --seed 50000 --out runs/val-v3/v3-seed"$seed"
  done
  BEST=$(python -c 'import json, sys; print(max(sys.argv[1:], key=lambda d: json.load(open(d + "/summary.json"))["safe_success_rate"]).split("/")[-1])' $(for seed in $SEEDS; do echo runs/val-v3/v3-seed"$seed"; done))
  fourws eval --env $ENV --policy runs/"$BEST" --trust --seed 10000 --out runs/"$BEST"/eval
  fourws ship runs/"$BEST" --name ppo_croprownav_v3 --trust --eval runs/"$BEST"/eval/results.json
fi

if [ "$STAGE" != train ]; then
  E="fourws eval --env $ENV --episodes 420 --seed 10000"
  for policy in random heuristic pd ppo_croprownav_v2; do
    $E --policy $policy --out runs/eval-v3/$policy-geometric
  done
  $E --policy pd --ablate track_error --out runs/eval-v3/pd-geometric-blind
  # What the runs do to policies trained without them, and to the PD follower (docs/conditions.md).
  for policy in pd ppo_croprownav_v2; do
    fourws eval --env $ENV --episodes 420 --seed 50000 --policy $policy --out runs/val-v3/$policy
  done
  for seed in $SEEDS; do
    $E --policy runs/v3-seed"$seed" --trust --out runs/eval-v3/v3-seed"$seed"-geometric
    $E --policy runs/v3-seed"$seed" --trust --ablate track_error --out runs/eval-v3/v3-seed"$seed"-geometric-blind
    $E --policy runs/v3-seed"$seed" --trust --camera image --workers 2 --out runs/eval-v3/v3-seed"$seed"-image
    fourws eval --env $ENV --episodes 420 --seed 50000 --policy runs/v3-seed"$seed" --trust --camera image \
      --workers 2 --out runs/val-v3/v3-seed"$seed"-image
  done
  # Paired comparisons: python scripts/results_table_v1.py runs/eval-v3 --pair v3-seed0-geometric pd-geometric
fi
