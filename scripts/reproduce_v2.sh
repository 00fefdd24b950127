#!/usr/bin/env bash
# Reproduce the CropRowNav-v2 numbers of docs/results.md (section 7).
# Calibration: examples/camera_error_model.py measures the image detector's errors on CropRowNav-v1
# episodes from seed 60000 (IMAGE_MATCHED_NOISE was fixed from them before any v2 training).
# Training: three seeded PPO runs with the shipped hyperparameters (v2 has v1's section of
# fourws/rl/hyperparams/ppo.yml); the one with the best safe success on 420 validation episodes
# (seeds 50000-50419) is shipped as ppo_croprownav_v2. Evaluation: 420 episodes on seeds
# 10000-10419, which training and selection never see. Image mode is v1's with the anchor gate
# (tests/test_v2.py), so every policy is evaluated with images again.
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:-all}   # train | eval | all
ENV=fourws/CropRowNav-v2
SEEDS="0 1 2"

if [ "$STAGE" != eval ]; then
  python examples/camera_error_model.py > runs/camera_error_model.txt
  python examples/camera_error_model.py --sensor v2 > runs/camera_error_model_v2.txt
  for seed in $SEEDS; do
    fourws train --env $ENV --seed "$seed" --eval-every 100000 --eval-episodes 100 --out runs/v2-envs64-seed"$seed"
    # Model selection on validation episodes only; trusted: our own runs' VecNormalize pickles.
    fourws eval --env $ENV --policy runs/v2-envs64-seed"$seed" --trust --seed 50000 --out runs/val-v2/v2-envs64-seed"$seed"
  done
  # Image fine-tuning: each seed trained on for 200k steps with image cameras, at a constant
  # learning rate of 1e-4 (a third of the rate the runs started with; theirs had decayed to 0).
  # Then each fine-tuned run trained on for 300k more steps, the same way.
  for seed in $SEEDS; do
    fourws train --env $ENV --init runs/v2-envs64-seed"$seed" --trust --timesteps 200000 --seed "$seed" \
      --set learning_rate=1e-4 --env-kwargs '{"camera_mode": "image"}' --out runs/v2ft-image-seed"$seed"
    fourws train --env $ENV --init runs/v2ft-image-seed"$seed" --trust --timesteps 300000 --seed "$seed" \
      --set learning_rate=1e-4 --env-kwargs '{"camera_mode": "image"}' --out runs/v2ft2-image-seed"$seed"
    fourws eval --env $ENV --policy runs/v2ft2-image-seed"$seed" --trust --seed 50000 --out runs/val-v2/v2ft2-image-seed"$seed"
    for name in v2-envs64-seed"$seed" v2ft-image-seed"$seed" v2ft2-image-seed"$seed"; do
      fourws eval --env $ENV --policy runs/$name --trust --seed 50000 --camera image --workers 2 \
        --out runs/val-v2/$name-image
    done
  done
  BEST=$(python -c 'import json, sys; print(max(sys.argv[1:], key=lambda d: json.load(open(d + "/summary.json"))["safe_success_rate"]).split("/")[-1])' $(for seed in $SEEDS; do echo runs/val-v2/v2-envs64-seed"$seed"; done))
  fourws eval --env $ENV --policy runs/"$BEST" --trust --seed 10000 --out runs/"$BEST"/eval
  fourws ship runs/"$BEST" --name ppo_croprownav_v2 --trust --eval runs/"$BEST"/eval/results.json
fi

if [ "$STAGE" != train ]; then
  E="fourws eval --env $ENV --episodes 420 --seed 10000 --workers 2"
  for policy in random heuristic pd ppo_croprownav_v1; do
    $E --policy $policy --out runs/eval-v2/$policy-potato_v1-geometric
    $E --policy $policy --camera image --out runs/eval-v2/$policy-potato_v1-image
  done
  # The PD follower on validation episodes with other gates (docs/conditions.md); null: no gate.
  for gate in 0.05 0.1 null; do
    fourws eval --env $ENV --episodes 420 --seed 50000 --policy pd --env-kwargs "{\"anchor_gate\": $gate}" \
      --out runs/val-v2/pd-gate-$gate
  done
  # v2's cameras with v1's ungated re-anchoring (docs/conditions.md).
  for policy in pd ppo_croprownav_v1; do
    $E --policy $policy --env-kwargs '{"anchor_gate": null}' --out runs/v2-ungated/$policy
  done
  $E --policy pd --ablate track_error --out runs/eval-v2/pd-potato_v1-geometric-blind
  fourws eval --env $ENV --episodes 420 --seed 50000 --policy pd --out runs/val-v2/pd
  fourws eval --env $ENV --episodes 420 --seed 50000 --policy pd --camera image --workers 2 --out runs/val-v2/pd-image
  for seed in $SEEDS; do
    name=v2-envs64-seed"$seed"
    $E --trust --policy runs/$name --out runs/eval-v2/$name-potato_v1-geometric
    $E --trust --policy runs/$name --ablate track_error --out runs/eval-v2/$name-potato_v1-geometric-blind
    $E --trust --policy runs/$name --camera image --out runs/eval-v2/$name-potato_v1-image
    for name in v2ft-image-seed"$seed" v2ft2-image-seed"$seed"; do
      for camera in geometric image; do
        $E --trust --policy runs/$name --camera $camera --out runs/eval-v2/$name-potato_v1-$camera
      done
    done
  done
  # How much the shipped seed (seed 1) reads its track-error input itself (the input alone blinded).
  for camera in geometric image; do
    $E --trust --policy runs/v2-envs64-seed1 --camera $camera --ablate track_error --ablate-scope input \
      --out runs/eval-v2/v2-envs64-seed1-potato_v1-$camera-blind-input
  done
  # The other layouts (the error model and the gate as calibrated on potato_v1).
  for layout in potato potato_large maize basil; do
    for policy in random heuristic pd $(for seed in $SEEDS; do echo runs/v2-envs64-seed"$seed"; done); do
      $E --trust --policy "$policy" --layout $layout --out runs/eval-v2/"$(basename "$policy")"-$layout-geometric
    done
    for policy in pd runs/v2-envs64-seed1; do
      $E --trust --policy $policy --layout $layout --camera image --out runs/eval-v2/"$(basename $policy)"-$layout-image
    done
  done
  python scripts/results_table_v1.py runs/eval-v2
  fourws curves runs/v2-envs64-seed* --band minmax --out docs/img/v2_curves.png
fi
