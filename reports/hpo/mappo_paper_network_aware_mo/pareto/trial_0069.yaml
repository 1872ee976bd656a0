# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 69 (completion_rate=36.3, battery_usage=54.28).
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
  reward_local: 11.2578696555431
  penalty_slow_drone: 1.9509239391534092
  delay_coef: 1.1788580643859559
  delay_cap: 4.229107968659142
  reward_offload: 9.268234478876595
  priority_coef: 2.2844036171989743
  wait_coef: 0.2882042581229318
  cloud_cost: 3.362615910352616
  penalty_transfer_failed: 5.44944817336716
  penalty_invalid: 1.1088887960860672
  queue_coef: 0.17711039432833117
  battery_coef: 0.15207115928162065
  penalty_battery_empty: 9.051942253388091
  reward_task_complete: 13.485390684277126
  penalty_deadline_miss: 25.348545293991396
  w_latency: 0.5631475324062761
  w_energy: 0.43685246759372387
