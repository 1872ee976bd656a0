# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 11 (completion_rate=43.47, battery_usage=59.52).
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
  reward_local: 5.661922881403582
  penalty_slow_drone: 1.591791398465296
  delay_coef: 0.4590359237945301
  delay_cap: 3.919534061997438
  reward_offload: 5.88825520208814
  priority_coef: 1.1849977928794166
  wait_coef: 0.07987854009778925
  cloud_cost: 6.8274471697946115
  penalty_transfer_failed: 9.83816850890518
  penalty_invalid: 0.39478241287790217
  queue_coef: 0.060528326699144507
  battery_coef: 0.39422086715485843
  penalty_battery_empty: 13.77836059567283
  reward_task_complete: 65.4294950420711
  penalty_deadline_miss: 18.507960614683878
  w_latency: 0.7388549614191133
  w_energy: 0.26114503858088667
