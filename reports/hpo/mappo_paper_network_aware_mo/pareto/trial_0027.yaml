# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 27 (completion_rate=24.23, battery_usage=38.97).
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
  reward_local: 10.229936008666364
  penalty_slow_drone: 0.11936142333278488
  delay_coef: 1.2138928711385113
  delay_cap: 4.25926481415149
  reward_offload: 8.829135833580846
  priority_coef: 3.642390884851808
  wait_coef: 0.2895700684253062
  cloud_cost: 3.5025971031933167
  penalty_transfer_failed: 5.859243491184765
  penalty_invalid: 0.6749746957201737
  queue_coef: 0.13934868458161787
  battery_coef: 0.11733881350796176
  penalty_battery_empty: 8.278636901356535
  reward_task_complete: 12.145731859601756
  penalty_deadline_miss: 26.454589502147886
  w_latency: 0.43999461172329557
  w_energy: 0.5600053882767044
