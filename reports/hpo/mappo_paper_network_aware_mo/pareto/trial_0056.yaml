# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 56 (completion_rate=32.21, battery_usage=47.63).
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
  reward_local: 9.91409410844955
  penalty_slow_drone: 1.4683217142217841
  delay_coef: 1.0493485184287827
  delay_cap: 5.043753527479137
  reward_offload: 11.397701837987082
  priority_coef: 2.56062750640131
  wait_coef: 0.29090724883049357
  cloud_cost: 2.826692250382339
  penalty_transfer_failed: 7.105321356324419
  penalty_invalid: 1.0787315216204303
  queue_coef: 0.29490344448561767
  battery_coef: 0.18507002060579264
  penalty_battery_empty: 9.522153274408115
  reward_task_complete: 12.78998724312488
  penalty_deadline_miss: 11.156483968243823
  w_latency: 0.42504809703636093
  w_energy: 0.5749519029636391
