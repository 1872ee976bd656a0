# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 15 (completion_rate=48.11, battery_usage=68.6).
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
  reward_local: 10.459452028333049
  penalty_slow_drone: 3.2773678932766086
  delay_coef: 0.4545349967990642
  delay_cap: 4.380613364983654
  reward_offload: 6.004620424081027
  priority_coef: 1.7866744280296052
  wait_coef: 0.08879633306001097
  cloud_cost: 4.291375409535646
  penalty_transfer_failed: 11.692057023481
  penalty_invalid: 1.635016388386867
  queue_coef: 0.10055115331630718
  battery_coef: 1.437238662347034
  penalty_battery_empty: 5.5770006095090405
  reward_task_complete: 71.19013165523042
  penalty_deadline_miss: 22.384272361443173
  w_latency: 0.7507914559844775
  w_energy: 0.2492085440155225
