#!/usr/bin/env bash
# Reproduce the CropRowNav-v1 and RowTracking-v1 numbers and figures of docs/results.md (section 6).
# Training: three seeded PPO runs with the shipped v1 hyperparameters (fourws/rl/hyperparams/ppo.yml:
# the paper's, with VecNormalize, the learning rate decayed linearly over 1M steps, an entropy
# bonus and 64 robots per update); the one with the best safe success on 420 validation episodes
# (seeds 50000-50419) is shipped as ppo_croprownav_v1. For comparison, three seeds each: the same
# for 2M steps; with the paper's 8 robots, and with 32 and 128; with 8 robots and without the
# entropy bonus; with a constant learning rate for 500k steps (the shipped hyperparameters
# before) and continued to 2M (their training-time evaluations show the decline after 500k); the
# paper's hyperparameters unchanged (2M steps); one seed with a larger network; SAC and TD3; the
# experiments of scripts/v1_learning_experiments.py; one RowTracking-v1 run, shipped as
# ppo_rowtracking_v1. Evaluation: 420 episodes on seeds 10000-10419, which training and
# selection never see (they evaluate on 50000+ and train on 0-9999).
set -euo pipefail
cd "$(dirname "$0")/.."
STAGE=${1:-all}   # train | eval | all
ENV=fourws/CropRowNav-v1
SEEDS="0 1 2"
# runs/v1-GROUP-seedS for every seed of the groups given.
runs() { for group in "$@"; do for seed in $SEEDS; do echo "runs/v1-$group-seed$seed"; done; done; }

if [ "$STAGE" != eval ]; then
  T="fourws train --env $ENV --algo ppo"
  EIGHT="--set n_envs=8"  # the paper's 8 robots (256 steps each per update) instead of the file's 64
  CONSTANT="$EIGHT --set learning_rate=0.0003 --set ent_coef=0.0"  # the paper's constant rate, no entropy bonus
  for seed in $SEEDS; do
    $T --seed "$seed" --eval-every 100000 --eval-episodes 100 --out runs/v1-envs64-seed"$seed"  # shipped
    $T --seed "$seed" --eval-every 100000 --eval-episodes 100 --timesteps 2000000 --out runs/v1-envs64-2m-seed"$seed"
    for n in 8 32 128; do
      group=envs$n; [ $n = 8 ] && group=ent
      $T --seed "$seed" --eval-every 100000 --eval-episodes 100 --set n_envs=$n --out runs/v1-$group-seed"$seed"
    done
    $T --seed "$seed" --eval-every 100000 --eval-episodes 100 $EIGHT --set ent_coef=0.0 \
      --out runs/v1-linlr-seed"$seed"
    $T --seed "$seed" --eval-every 250000 --eval-episodes 100 $CONSTANT --timesteps 500000 \
      --out runs/v1-ppo-norm-seed"$seed"
    $T --seed "$seed" --eval-every 250000 --eval-episodes 100 $CONSTANT --set normalize=false \
      --timesteps 2000000 --out runs/v1-ppo-seed"$seed"
    $T --seed "$seed" --eval-every 250000 --eval-episodes 100 $CONSTANT --timesteps 2000000 \
      --out runs/v1-ppo-norm2m-seed"$seed"
  done
  $T --seed 0 --eval-every 100000 --eval-episodes 100 $EIGHT --set ent_coef=0.0 \
    --set 'policy_kwargs=dict(net_arch=[256, 256])' --out runs/v1-big-seed0
  # Other algorithms, with their shipped defaults, as tried (docs/results.md, section 6).
  for seed in $SEEDS; do
    for algo in sac td3; do
      fourws train --env $ENV --algo $algo --seed "$seed" --timesteps 60000 --out runs/v1-$algo-seed"$seed"
    done
  done
  # and one TD3 run for longer.
  fourws train --env $ENV --algo td3 --seed 0 --timesteps 200000 --eval-every 50000 --eval-episodes 100 \
    --out runs/v1-td3long-seed0
  # Residual PPO on the PD follower, PPO with a near-miss penalty, and PPO alone through the
  # same script: the paper's hyperparameters for 600k steps, and the first two with the shipped
  # v1 ones (with 8 robots) for 1M, as is PPO warm-started by imitation of the PD follower;
  # evaluated on the 420 test episodes every 100k. The residual also with the shipped 64 robots.
  X="python scripts/v1_learning_experiments.py"
  V1="--recipe v1 --robots 8 --timesteps 1000000"
  for seed in $SEEDS; do
    $X --residual 0.5 --seed "$seed" --out runs/v1-residual-seed"$seed"
    $X --proximity 1 --seed "$seed" --out runs/v1-proximity-seed"$seed"
    $X $V1 --residual 0.5 --seed "$seed" --out runs/v1-residual-ent-seed"$seed"
    $X $V1 --proximity 1 --seed "$seed" --out runs/v1-proximity-ent-seed"$seed"
    $X $V1 --imitate 200000 --seed "$seed" --out runs/v1-imitate-ent-seed"$seed"
    $X --recipe v1 --robots 64 --timesteps 1000000 --eval-every 250000 --residual 0.5 --seed "$seed" \
      --out runs/v1-residual-envs64-seed"$seed"
  done
  $X --seed 0 --out runs/v1-plain-seed0
  # Model selection on validation episodes only; trusted: our own runs' VecNormalize pickles,
  # read once and shipped as plain numbers.
  for seed in $SEEDS; do
    fourws eval --env $ENV --policy runs/v1-envs64-seed"$seed" --trust --episodes 420 --seed 50000 \
      --out runs/val-v1/v1-envs64-seed"$seed"
  done
  BEST=$(python -c 'import json, sys; print(max(sys.argv[1:], key=lambda d: json.load(open(d + "/summary.json"))["safe_success_rate"]).split("/")[-1])' runs/val-v1/v1-envs64-seed*)
  fourws eval --env $ENV --policy runs/"$BEST" --trust --episodes 420 --seed 10000 --out runs/"$BEST"/eval
  fourws ship runs/"$BEST" --name ppo_croprownav_v1 --trust --eval runs/"$BEST"/eval/results.json
  fourws train --env fourws/RowTracking-v1 --algo ppo --seed 0 --out runs/v1-row-ppo-seed0
  fourws eval --env fourws/RowTracking-v1 --policy runs/v1-row-ppo-seed0 --episodes 200 --seed 30000 \
    --out runs/v1-row-ppo-seed0/eval
  fourws ship runs/v1-row-ppo-seed0 --name ppo_rowtracking_v1 --eval runs/v1-row-ppo-seed0/eval/results.json
fi

if [ "$STAGE" != train ]; then
  E="fourws eval --env $ENV --episodes 420 --seed 10000 --workers 2"
  POLICIES="random heuristic pd $(runs envs64 ent linlr ppo-norm ppo)"
  E="$E --trust"  # the runs' own VecNormalize statistics
  for layout in potato_v1 potato potato_large maize basil; do
    for camera in geometric image; do
      for policy in $POLICIES; do
        name=$(basename "$policy")
        $E --policy "$policy" --layout $layout --camera $camera --out runs/eval-v1/$name-$layout-$camera
      done
    done
  done
  # The residual runs' last evaluation (their policy is the PD follower plus PPO's correction,
  # which fourws eval does not load) joins the tables as it is.
  for seed in $SEEDS; do
    mkdir -p runs/eval-v1/v1-residual-envs64-seed"$seed"-potato_v1-geometric
    cp runs/v1-residual-envs64-seed"$seed"/{summary.json,episodes.csv} runs/eval-v1/v1-residual-envs64-seed"$seed"-potato_v1-geometric/
  done
  for policy in $(runs sac td3 envs32 envs128 envs64-2m) runs/v1-td3long-seed0 runs/v1-big-seed0; do
    $E --policy "$policy" --out runs/eval-v1/"$(basename "$policy")"-potato_v1-geometric
  done
  for policy in $(runs envs32 envs128 envs64-2m); do
    $E --policy "$policy" --camera image --out runs/eval-v1/"$(basename "$policy")"-potato_v1-image
  done
  # What the cameras contribute: blinded, they see nothing, so the policy reads "nothing seen"
  # and the odometry is not re-anchored (the same episodes in both camera modes, so geometric only).
  # With --ablate-scope input only the policy's track-error input is blinded: how much it reads them.
  for policy in pd $(runs envs64 ent linlr ppo-norm ppo envs32 envs128 envs64-2m); do
    name=$(basename "$policy")
    $E --policy "$policy" --ablate track_error --out runs/eval-v1/$name-potato_v1-geometric-blind
    $E --policy "$policy" --ablate track_error --ablate-scope input --out runs/eval-v1/$name-potato_v1-geometric-blind-input
  done
  for policy in pd $(runs envs64 ent ppo-norm); do
    $E --policy "$policy" --camera image --ablate track_error --ablate-scope input \
      --out runs/eval-v1/"$(basename "$policy")"-potato_v1-image-blind-input
  done
  # The validation episodes (the shipped seeds' are evaluated before shipping) for the other
  # PPO runs and the PD follower.
  for policy in pd runs/v1-big-seed0 $(runs ent linlr ppo-norm envs32 envs128 envs64-2m); do
    fourws eval --env $ENV --episodes 420 --seed 50000 --workers 2 --trust --policy "$policy" \
      --out runs/val-v1/"$(basename "$policy")"
  done
  # The PD follower on images that look like the CRBD photographs (docs/sim_to_real.md).
  $E --policy pd --layout potato_crbd --camera image --out runs/eval-v1/pd-potato_crbd-image
  # Where the PD follower fails, and the two ways tried to make learning beat it (section 6).
  python scripts/v1_failure_analysis.py --json runs/v1_failures.json
  fourws curves $(runs ent) --band minmax --out docs/img/v1_curves_ent.png
  fourws curves $(runs envs64) --band minmax --out docs/img/v1_curves_envs64.png
  fourws curves $(runs ppo-norm) --band minmax --out docs/img/v1_curves_norm.png
  fourws eval --env fourws/RowTracking-v1 --policy p --episodes 200 --seed 30000 --out runs/eval-row-v1-p
  fourws curves $(runs ppo) --band minmax --out docs/img/v1_curves.png
  python scripts/results_table_v1.py runs/eval-v1 --figure docs/img/v1_trajectories.png \
    --curves docs/img/v1_safe_success_training.png
fi
