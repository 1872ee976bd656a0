# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 3 (completion_rate=10.4, battery_usage=23.79).
# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format),
# or as its own row: python experiments/ablation.py --methods default,best.yaml
# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.
method: mappo
default:
  n_envs: 8
  n_steps: 128
  batch_size: 256
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.02
  vf_coef: 0.5
  max_grad_norm: 0.5
  actor_lr: 0.0003
  critic_lr: 0.0005
  lr_schedule: constant
  normalize_advantage: true
  normalize_value: true
  actor_net:
  - 128
  - 128
  critic_net:
  - 256
  - 256
  ortho_init: true
  target_kl: null
  lstm_hidden_size: 64
  env_steps: 200000
  reward_mode: team
env_overrides:
  reward_local: 4.3234943590452115
  penalty_slow_drone: 4.16309922773969
  delay_coef: 1.1894194513297907
  delay_cap: 8.830109334221373
  reward_offload: 15.700656791258696
  priority_coef: 4.096213538975256
  wait_coef: 0.13844380867587955
  cloud_cost: 8.024762586578099
  penalty_transfer_failed: 7.956860646723331
  penalty_invalid: 1.2223810830983157
  queue_coef: 0.031727020667982865
  battery_coef: 1.694503994906603
  penalty_battery_empty: 11.39326979150129
  reward_task_complete: 39.02633579933665
  penalty_deadline_miss: 23.22778060523135
  w_latency: 0.6645402136605301
  w_energy: 0.33545978633946993
