# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 53 (completion_rate=27.15, battery_usage=40.36).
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
  reward_local: 8.173867340551354
  penalty_slow_drone: 1.8938608670398922
  delay_coef: 1.3919515447685011
  delay_cap: 3.790663951216656
  reward_offload: 9.371303145071415
  priority_coef: 1.7552140208443052
  wait_coef: 0.2831466223003563
  cloud_cost: 2.1938907524055082
  penalty_transfer_failed: 5.7741615470763135
  penalty_invalid: 0.33360711063179693
  queue_coef: 0.25317460875879577
  battery_coef: 0.17400532326689472
  penalty_battery_empty: 6.683210106756963
  reward_task_complete: 18.416998902322923
  penalty_deadline_miss: 13.061626501203598
  w_latency: 0.4912350709502571
  w_energy: 0.5087649290497429
