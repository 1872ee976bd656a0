# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 57 (completion_rate=28.17, battery_usage=43.91).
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
  reward_local: 9.622451730118664
  penalty_slow_drone: 2.8860849385877794
  delay_coef: 1.440846217329432
  delay_cap: 4.6213966323316615
  reward_offload: 10.136858299859254
  priority_coef: 1.5434274888326804
  wait_coef: 0.26448858522878377
  cloud_cost: 2.9457702762724898
  penalty_transfer_failed: 5.177989543388579
  penalty_invalid: 0.3855382071509582
  queue_coef: 0.4391947709068571
  battery_coef: 0.1135707185942251
  penalty_battery_empty: 4.694214915468633
  reward_task_complete: 16.42149372461024
  penalty_deadline_miss: 17.5192140478104
  w_latency: 0.3909069171467787
  w_energy: 0.6090930828532213
