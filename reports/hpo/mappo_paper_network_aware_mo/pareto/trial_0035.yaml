# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 35 (completion_rate=20.48, battery_usage=35.26).
# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format)
# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.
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
  reward_local: 8.630222219597764
  penalty_slow_drone: 0.6803501658539562
  delay_coef: 1.3480862625645307
  delay_cap: 4.236604284192255
  reward_offload: 8.035543939051236
  priority_coef: 2.7898748038396137
  wait_coef: 0.10053091518496116
  cloud_cost: 3.2019792007898054
  penalty_transfer_failed: 5.751874551766636
  penalty_invalid: 0.9190331284463887
  queue_coef: 0.11328873359187791
  battery_coef: 0.1039285100571893
  penalty_battery_empty: 8.244653478764794
  reward_task_complete: 10.192834121041408
  penalty_deadline_miss: 37.77239936322701
  w_latency: 0.5014265885118872
  w_energy: 0.49857341148811285
