# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 43 (completion_rate=23.8, battery_usage=37.79).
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
  reward_local: 8.960527300688163
  penalty_slow_drone: 1.934773774755536
  delay_coef: 0.7768080521670729
  delay_cap: 3.0066315971577025
  reward_offload: 12.531004650187352
  priority_coef: 1.6470678756168797
  wait_coef: 0.01708924231836012
  cloud_cost: 2.844299652146142
  penalty_transfer_failed: 8.111561343028185
  penalty_invalid: 0.5031085357212762
  queue_coef: 0.3864961563540613
  battery_coef: 0.14362495701715375
  penalty_battery_empty: 8.461657131841172
  reward_task_complete: 22.677097460318024
  penalty_deadline_miss: 15.320889924802735
  w_latency: 0.5329990195834129
  w_energy: 0.4670009804165871
