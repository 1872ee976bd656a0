# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 59 (completion_rate=31.79, battery_usage=46.04).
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
  reward_local: 9.786794248366649
  penalty_slow_drone: 1.6449243433458487
  delay_coef: 1.2968186896119942
  delay_cap: 3.6437422147480016
  reward_offload: 11.956071894160118
  priority_coef: 3.517991862333173
  wait_coef: 0.2163720724248047
  cloud_cost: 1.8739586170960059
  penalty_transfer_failed: 6.393712805368532
  penalty_invalid: 0.8202639154953396
  queue_coef: 0.27844762300152015
  battery_coef: 0.18364769052907998
  penalty_battery_empty: 7.689213503741657
  reward_task_complete: 14.836525490892182
  penalty_deadline_miss: 14.013657340089559
  w_latency: 0.5873030590135506
  w_energy: 0.4126969409864494
