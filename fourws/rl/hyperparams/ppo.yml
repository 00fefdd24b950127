# PPO hyperparameters of `fourws train --algo ppo`, in rl-baselines3-zoo's format: one
# section per environment id, `n_steps` per robot (an update is n_steps x n_envs steps).
# This is the paper's table ("PPO Hyperparameters"): 2048 steps per update collected
# from 8 robots of the natively batched environment. `fourws train --n-envs N` keeps the
# 2048 steps per update (n_steps becomes 2048 / N); `--set n_envs=N` does not.
# Copy this file, edit it and pass it with `fourws train --hyperparams FILE.yml`.
fourws/CropRowNav-v0: &ppo
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 3e-4
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2

# CropRowNav-v1: the paper's hyperparameters with VecNormalize (observations and rewards),
# the learning rate decayed linearly to 0 over 1M steps, an entropy bonus of 0.01 and 64
# robots per update instead of 8 (docs/results.md, section 6). Safe success on 420
# validation episodes, mean of three seeds: 74.6 % with VecNormalize and the paper's
# constant rate at 500k steps (it degrades after that), 74.8 % with the decayed rate at
# 1M, 79.5 % with the entropy bonus too, 91.7 % with 64 robots (16384 steps per update).
# Without VecNormalize, 2M steps reach 42-72 % on the training-time evaluation episodes.
fourws/CropRowNav-v1: &ppo_v1
  <<: *ppo
  n_envs: 64
  n_timesteps: 1000000
  learning_rate: lin_3e-4
  ent_coef: 0.01
  normalize: true

# CropRowNav-v2 differs from v1 only in its cameras' errors: v1's hyperparameters.
fourws/CropRowNav-v2:
  <<: *ppo_v1

# So does CropRowNav-v3.
fourws/CropRowNav-v3:
  <<: *ppo_v1

fourws/RowTracking-v0:
  <<: *ppo
  n_timesteps: 150000

fourws/RowTracking-v1:
  <<: *ppo
  n_timesteps: 150000

# Any other registered Gymnasium id.
default:
  <<: *ppo
