# Tuned by hpo/tune_reward.py: study 'mappo_network_aware_reward_v2', trial 33 (episode_reward_mean=135.4).
# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format)
# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.
default:
  n_envs: 8
  n_steps: 64
  batch_size: 512
  n_epochs: 8
  gamma: 0.99
  gae_lambda: 0.92
  clip_range: 0.4
  ent_coef: 0.0008005380379826158
  vf_coef: 0.5
  max_grad_norm: 0.5
  actor_lr: 0.00044026370682263214
  critic_lr: 0.0009299138741860183
  lr_schedule: constant
  normalize_advantage: true
  normalize_value: true
  actor_net:
  - 64
  - 64
  critic_net:
  - 128
  - 128
  ortho_init: true
  target_kl: null
  lstm_hidden_size: 64
  env_steps: 200000
  reward_mode: team
env_overrides:
  reward_local: 18.506019142043847
  penalty_slow_drone: 0.050848915510322445
  delay_coef: 0.5483567514828354
  delay_cap: 2.994670912713053
  reward_offload: 8.20425959000343
  priority_coef: 1.4922182286667762
  wait_coef: 0.07466460755186809
  cloud_cost: 2.9120186702332704
  penalty_transfer_failed: 10.069150074399438
  penalty_invalid: 1.4610094181808586
  queue_coef: 0.4055158522654415
  battery_coef: 0.15460795527961696
  penalty_battery_empty: 18.45465675847609
  reward_task_complete: 38.97303603088645
  penalty_deadline_miss: 30.886715383330696
  w_latency: 0.6662854090634194
  w_energy: 0.3337145909365806
