# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 55 (completion_rate=39.21, battery_usage=56.21).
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
  reward_local: 12.221093935878557
  penalty_slow_drone: 2.7385024756594585
  delay_coef: 1.044923724806701
  delay_cap: 4.15686761261384
  reward_offload: 11.33405766171969
  priority_coef: 2.172468618381693
  wait_coef: 0.2476078503472844
  cloud_cost: 2.3043209685985007
  penalty_transfer_failed: 7.6125885177522985
  penalty_invalid: 0.17573099823448537
  queue_coef: 0.4937787103817014
  battery_coef: 0.17414343388330852
  penalty_battery_empty: 7.456157808529
  reward_task_complete: 15.893166381012014
  penalty_deadline_miss: 14.788627181319216
  w_latency: 0.47102430493819614
  w_energy: 0.5289756950618039
