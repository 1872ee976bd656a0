# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 41 (completion_rate=38.81, battery_usage=55.76).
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
  reward_local: 7.271037515380671
  penalty_slow_drone: 2.794513436279546
  delay_coef: 1.2584691077033625
  delay_cap: 4.29184023940804
  reward_offload: 10.037671012653366
  priority_coef: 1.5257903794138432
  wait_coef: 0.22521538141144062
  cloud_cost: 1.6074153276931107
  penalty_transfer_failed: 10.105096645476046
  penalty_invalid: 0.3997318240720104
  queue_coef: 0.33981989106205307
  battery_coef: 0.10627198978331974
  penalty_battery_empty: 7.039336651749767
  reward_task_complete: 54.276374824335775
  penalty_deadline_miss: 17.63149711669189
  w_latency: 0.6071511770056045
  w_energy: 0.3928488229943955
