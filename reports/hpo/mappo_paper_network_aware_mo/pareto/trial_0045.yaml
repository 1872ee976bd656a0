# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 45 (completion_rate=49.51, battery_usage=74.19).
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
  reward_local: 10.771458753170826
  penalty_slow_drone: 2.60140020927521
  delay_coef: 0.20470801523940457
  delay_cap: 1.4985565131112266
  reward_offload: 15.20779145937653
  priority_coef: 4.529306673597984
  wait_coef: 0.1785572518135217
  cloud_cost: 4.7472069818545775
  penalty_transfer_failed: 28.76907132571355
  penalty_invalid: 2.0255557758402607
  queue_coef: 0.046257104715857485
  battery_coef: 0.14571854849449148
  penalty_battery_empty: 6.886364319540052
  reward_task_complete: 63.72839289509009
  penalty_deadline_miss: 14.015885669863405
  w_latency: 0.47078100566818265
  w_energy: 0.5292189943318173
