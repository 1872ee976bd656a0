# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 71 (completion_rate=16.59, battery_usage=30).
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
  reward_local: 6.958014859340497
  penalty_slow_drone: 1.9374532581063413
  delay_coef: 1.4979527556562038
  delay_cap: 3.4273624378322363
  reward_offload: 9.999360253482315
  priority_coef: 2.284716054147419
  wait_coef: 0.26264456126794594
  cloud_cost: 2.612027029524449
  penalty_transfer_failed: 6.336721006848007
  penalty_invalid: 0.3596598674966728
  queue_coef: 0.3475056651305714
  battery_coef: 0.48032094913429557
  penalty_battery_empty: 4.244106220739866
  reward_task_complete: 15.582289037955222
  penalty_deadline_miss: 14.369085575729184
  w_latency: 0.48530632403254675
  w_energy: 0.5146936759674532
