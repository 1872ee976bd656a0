# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 48 (completion_rate=51.91, battery_usage=79.4).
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
  reward_local: 10.449734933995112
  penalty_slow_drone: 2.7141261327811446
  delay_coef: 0.26870458934808344
  delay_cap: 3.2903806307000307
  reward_offload: 14.25974790892917
  priority_coef: 2.920593552318627
  wait_coef: 0.1756085840241437
  cloud_cost: 4.746337485198048
  penalty_transfer_failed: 29.443414040960548
  penalty_invalid: 2.014480673144817
  queue_coef: 0.05840412361303588
  battery_coef: 0.1588351775696441
  penalty_battery_empty: 4.8579674100829795
  reward_task_complete: 28.10184382668406
  penalty_deadline_miss: 16.520069173617948
  w_latency: 0.4713602767087643
  w_energy: 0.5286397232912357
