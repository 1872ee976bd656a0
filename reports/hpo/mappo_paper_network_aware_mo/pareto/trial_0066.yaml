# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 66 (completion_rate=27.44, battery_usage=40.88).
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
  reward_local: 10.06868741556294
  penalty_slow_drone: 2.9823776051958495
  delay_coef: 1.4216458124798264
  delay_cap: 4.707542564937921
  reward_offload: 11.908819719781631
  priority_coef: 2.766570778375658
  wait_coef: 0.29030193066953364
  cloud_cost: 3.118379853042876
  penalty_transfer_failed: 6.582797327731469
  penalty_invalid: 0.6844470887227575
  queue_coef: 0.1680407491825153
  battery_coef: 0.10001303767122764
  penalty_battery_empty: 7.7382538269402
  reward_task_complete: 12.546008352324609
  penalty_deadline_miss: 14.43855628630754
  w_latency: 0.5704159178054966
  w_energy: 0.4295840821945034
