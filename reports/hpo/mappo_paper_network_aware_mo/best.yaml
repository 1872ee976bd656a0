# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 4 (completion_rate=52.28, battery_usage=81.22).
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
  reward_local: 10.676876837874032
  penalty_slow_drone: 2.7934491422287584
  delay_coef: 0.2965417140333273
  delay_cap: 2.782913401763909
  reward_offload: 13.210423961457513
  priority_coef: 4.857177090737289
  wait_coef: 0.09402725344777285
  cloud_cost: 7.230903541023826
  penalty_transfer_failed: 26.909728807400956
  penalty_invalid: 3.31062421248738
  queue_coef: 0.026297635483645207
  battery_coef: 0.11241168156296096
  penalty_battery_empty: 5.0569475521622405
  reward_task_complete: 71.46997524005891
  penalty_deadline_miss: 14.917341691652505
  w_latency: 0.45266457500303137
  w_energy: 0.5473354249969686
