# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 16 (completion_rate=18.2, battery_usage=32.57).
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
  reward_local: 7.6741788490936145
  penalty_slow_drone: 2.1491138725986025
  delay_coef: 0.6870486329357488
  delay_cap: 5.900405372413919
  reward_offload: 13.156750111360287
  priority_coef: 3.0247131484652963
  wait_coef: 0.2982147329685098
  cloud_cost: 1.4748944444366192
  penalty_transfer_failed: 10.744276931377103
  penalty_invalid: 1.19710955168405
  queue_coef: 0.1638277687243304
  battery_coef: 0.19542980324595008
  penalty_battery_empty: 16.654981393740318
  reward_task_complete: 16.887668221817638
  penalty_deadline_miss: 37.167982509354644
  w_latency: 0.5412289150498334
  w_energy: 0.4587710849501666
