# Tuned by hpo/tune_reward.py: study 'mappo_network_aware_reward', trial 19 (episode_reward_mean=127.6).
# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format)
# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.
default:
  n_envs: 8
  n_steps: 128
  batch_size: 128
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.3
  ent_coef: 0.0011717342901675413
  vf_coef: 0.5
  max_grad_norm: 0.5
  actor_lr: 0.00035592678637218455
  critic_lr: 6.084193923496532e-05
  lr_schedule: constant
  normalize_advantage: true
  normalize_value: true
  actor_net:
  - 256
  - 256
  critic_net:
  - 256
  - 256
  ortho_init: true
  target_kl: null
  lstm_hidden_size: 64
  env_steps: 200000
  reward_mode: team
env_overrides:
  reward_local: 14.63767896892699
  penalty_slow_drone: 4.776919512476231
  delay_coef: 0.9458889031387865
  delay_cap: 5.214932881169058
  reward_offload: 12.995020039445814
  priority_coef: 1.7721687523667913
  wait_coef: 0.2191826684644118
  cloud_cost: 3.0491412681076415
  penalty_transfer_failed: 27.71244386104099
  penalty_invalid: 0.46461580595165275
  queue_coef: 0.1761726865088463
  battery_coef: 0.12352341472071321
  penalty_battery_empty: 12.776927584438422
  reward_task_complete: 21.12365053615813
  penalty_deadline_miss: 11.307686962530827
  w_latency: 0.4663569236221449
  w_energy: 0.533643076377855
