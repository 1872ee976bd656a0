# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 33 (completion_rate=33.48, battery_usage=48.87).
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
  reward_local: 11.358456272948027
  penalty_slow_drone: 2.1826406364030335
  delay_coef: 1.3404851133242488
  delay_cap: 4.586782703591928
  reward_offload: 10.409839867721296
  priority_coef: 2.9274088833778276
  wait_coef: 0.2994735762888139
  cloud_cost: 2.6261225291012678
  penalty_transfer_failed: 5.182762202170174
  penalty_invalid: 1.1094411869280119
  queue_coef: 0.2598954011027841
  battery_coef: 0.16951287754804265
  penalty_battery_empty: 9.120924834931412
  reward_task_complete: 16.843734092866885
  penalty_deadline_miss: 16.530739282860452
  w_latency: 0.5041567431711553
  w_energy: 0.49584325682884467
