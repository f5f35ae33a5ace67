# What scripts/train_rl.py and scripts/bench_rl.py need besides the algorithm's hyperparameters
# (those are in hyperparams/<algo>.yml, RL Zoo's format, under the same env id). A new goal env
# (e.g. the handover) is added here and there, with no code change.
#
#   algo: sac | tqc | ppo (the hyperparameter file hyperparams/<algo>.yml)
#   env_kwargs: gymnasium.make keyword arguments (optional)
#   eval_freq: env steps (all training envs together) between evaluations
#   eval_episodes: episodes per evaluation (learning curve)
#   checkpoint_freq: env steps between checkpoints (--resume continues from the last)
#   scripted_policy: "module:Class" with Class.for_env(env, seed), .reset(obs), __call__(obs)
#   bench_episodes: held-out evaluation episodes per policy in bench_rl.py
#   quick_timesteps: training length of bench_rl.py --quick
kopt_gym/PushGoal-v0:
  algo: sac
  eval_freq: 5000
  eval_episodes: 20
  checkpoint_freq: 5000
  scripted_policy: baselines.goal_push:GoalPushPolicy
  bench_episodes: 100
  quick_timesteps: 3000
