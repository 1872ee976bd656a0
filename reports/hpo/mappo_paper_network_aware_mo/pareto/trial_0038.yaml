# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 38 (completion_rate=21.51, battery_usage=36.17).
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
  reward_local: 7.353213524244099
  penalty_slow_drone: 3.3245242533304538
  delay_coef: 1.1842360132024152
  delay_cap: 5.3348550379840844
  reward_offload: 12.223767778773801
  priority_coef: 1.9613355655660547
  wait_coef: 0.09619693205431248
  cloud_cost: 2.6856705243098897
  penalty_transfer_failed: 8.578356418302631
  penalty_invalid: 0.3755245231761719
  queue_coef: 0.41800660419695673
  battery_coef: 0.12632986729151624
  penalty_battery_empty: 9.028429539832164
  reward_task_complete: 20.496084436218545
  penalty_deadline_miss: 11.805428743101285
  w_latency: 0.47655843812243437
  w_energy: 0.5234415618775656
