# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 72 (completion_rate=20.63, battery_usage=34.76).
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
  reward_local: 8.087338892190758
  penalty_slow_drone: 1.9618592804719948
  delay_coef: 1.4914372315721312
  delay_cap: 3.1677039468708874
  reward_offload: 9.385046936059377
  priority_coef: 3.005878762314856
  wait_coef: 0.27525316704392677
  cloud_cost: 3.3611090069613136
  penalty_transfer_failed: 5.063891214568921
  penalty_invalid: 0.6680736144475711
  queue_coef: 0.34929284896509327
  battery_coef: 0.1867379127364452
  penalty_battery_empty: 4.785979055122356
  reward_task_complete: 26.99366337836294
  penalty_deadline_miss: 14.754361917057937
  w_latency: 0.56091151246993
  w_energy: 0.43908848753007
