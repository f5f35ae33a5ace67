# RL Zoo hyperparameters (rl_zoo3's format) for the kopt-gym goal tasks; scripts/train_rl.py
# reads the same file. Train with either tool:
#   python scripts/train_rl.py --env kopt_gym/PushGoal-v0 --out runs/rl
#   python -m rl_zoo3.train --algo tqc --gym-packages kopt_gym --env kopt_gym/PushGoal-v0 \
#       -conf baselines/rl/hyperparams/tqc.yml
# Why these values: RL Zoo's FetchPush TQC+HER settings (gamma 0.95, tau 0.05, lr 1e-3, HER
# 'future' with 4 sampled goals, observation normalisation), scaled to a 2-core CPU: two
# 256-unit layers instead of three of 512, batch 256 instead of 2048, and one gradient step
# per two env steps (2 envs, train_freq 1, gradient_steps 1). Not benchmarked: on this CPU a
# TQC gradient step costs 1.6x a SAC one, so hyperparams/sac.yml is what bench_rl.py trains.
kopt_gym/PushGoal-v0:
  n_timesteps: !!float 4e4
  policy: 'MultiInputPolicy'
  n_envs: 2
  buffer_size: 200000
  batch_size: 256
  gamma: 0.95
  learning_rate: !!float 1e-3
  tau: 0.05
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256], n_critics=2)"
