# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 13 (completion_rate=34.97, battery_usage=53.18).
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
  reward_local: 5.314122800590309
  penalty_slow_drone: 1.1343962096284934
  delay_coef: 1.077106766156408
  delay_cap: 5.896670322691403
  reward_offload: 10.040820592010117
  priority_coef: 1.248060002566101
  wait_coef: 0.2888585017670429
  cloud_cost: 3.0869569713457796
  penalty_transfer_failed: 12.0479331912944
  penalty_invalid: 2.7962447063211884
  queue_coef: 0.11340422189771777
  battery_coef: 0.7733595105110169
  penalty_battery_empty: 14.170282664724873
  reward_task_complete: 26.1999714080593
  penalty_deadline_miss: 39.5221371740663
  w_latency: 0.7266435615032627
  w_energy: 0.2733564384967373
