# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 40 (completion_rate=36.77, battery_usage=55.31).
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
  reward_local: 9.795133548263884
  penalty_slow_drone: 1.8401650919281172
  delay_coef: 1.0984480352761608
  delay_cap: 4.7039887644691385
  reward_offload: 7.387363690928286
  priority_coef: 3.6320852373853056
  wait_coef: 0.2880870074576463
  cloud_cost: 4.019449504906324
  penalty_transfer_failed: 5.913511039840853
  penalty_invalid: 0.7706340851650213
  queue_coef: 0.3336940890781942
  battery_coef: 0.11270890392200879
  penalty_battery_empty: 5.178829216271303
  reward_task_complete: 23.183670272226184
  penalty_deadline_miss: 33.292750633131185
  w_latency: 0.30541451996242097
  w_energy: 0.694585480037579
