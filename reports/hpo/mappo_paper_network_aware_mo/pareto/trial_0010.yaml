# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 10 (completion_rate=18.73, battery_usage=35.12).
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
  reward_local: 4.7992553431373945
  penalty_slow_drone: 2.679482029577558
  delay_coef: 1.0293125033077044
  delay_cap: 5.634002008524777
  reward_offload: 15.224326583871386
  priority_coef: 3.139497682258968
  wait_coef: 0.271020574586365
  cloud_cost: 2.2372723373161376
  penalty_transfer_failed: 8.481908681268964
  penalty_invalid: 2.3536050177742918
  queue_coef: 0.07193799951808628
  battery_coef: 0.16410838453657645
  penalty_battery_empty: 18.69515444712861
  reward_task_complete: 34.34361018218546
  penalty_deadline_miss: 47.54060515680778
  w_latency: 0.635598791210271
  w_energy: 0.36440120878972904
