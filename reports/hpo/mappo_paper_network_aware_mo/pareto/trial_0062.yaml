# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 62 (completion_rate=13.5, battery_usage=26.78).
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
  reward_local: 8.929703472558424
  penalty_slow_drone: 1.8661207377653621
  delay_coef: 1.4979674649854726
  delay_cap: 2.502678211420038
  reward_offload: 9.964468763873676
  priority_coef: 1.2666425079297363
  wait_coef: 0.2820174030198838
  cloud_cost: 1.512831429625995
  penalty_transfer_failed: 6.841685948745689
  penalty_invalid: 0.2184453208580225
  queue_coef: 0.28190517672617454
  battery_coef: 0.5289151255468421
  penalty_battery_empty: 6.757778983807062
  reward_task_complete: 16.053814021118438
  penalty_deadline_miss: 16.328795263378765
  w_latency: 0.5118026460548862
  w_energy: 0.48819735394511377
