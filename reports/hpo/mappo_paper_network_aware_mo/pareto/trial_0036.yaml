# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 36 (completion_rate=14.49, battery_usage=27.4).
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
  reward_local: 8.726324106057913
  penalty_slow_drone: 2.3494981605227356
  delay_coef: 1.1544022246396455
  delay_cap: 4.1380525605156695
  reward_offload: 12.023155106768762
  priority_coef: 1.5974935867007671
  wait_coef: 0.27542434948229993
  cloud_cost: 2.0512267296688496
  penalty_transfer_failed: 5.350830027663991
  penalty_invalid: 0.3455640034501121
  queue_coef: 0.4250642117733136
  battery_coef: 0.12899327423132415
  penalty_battery_empty: 6.516321200138266
  reward_task_complete: 19.075638086926535
  penalty_deadline_miss: 13.27976234939156
  w_latency: 0.48208273959008074
  w_energy: 0.5179172604099193
