# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 50 (completion_rate=14.91, battery_usage=30.69).
# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format)
# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.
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
  reward_local: 9.170914390727349
  penalty_slow_drone: 2.0748068501191614
  delay_coef: 1.290029886921887
  delay_cap: 5.958018160954335
  reward_offload: 15.70619507175724
  priority_coef: 2.802981321618591
  wait_coef: 0.2757177293993869
  cloud_cost: 1.6929600951050217
  penalty_transfer_failed: 7.732507929376986
  penalty_invalid: 1.188999288800547
  queue_coef: 0.48938440158553453
  battery_coef: 0.5277557472454746
  penalty_battery_empty: 7.110255786166752
  reward_task_complete: 17.41661893314172
  penalty_deadline_miss: 17.407867513081374
  w_latency: 0.458796041171617
  w_energy: 0.541203958828383
