# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 52 (completion_rate=41.36, battery_usage=57.15).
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
  reward_local: 10.80178238845696
  penalty_slow_drone: 2.6881401478861497
  delay_coef: 1.033615753282843
  delay_cap: 5.3338946460669945
  reward_offload: 13.968980005332412
  priority_coef: 2.521232680991818
  wait_coef: 0.12829743945762606
  cloud_cost: 2.599314089425341
  penalty_transfer_failed: 7.5131669920173
  penalty_invalid: 0.26024233019797244
  queue_coef: 0.47532626390386656
  battery_coef: 0.12623623418988922
  penalty_battery_empty: 7.180259716749868
  reward_task_complete: 29.410371998030328
  penalty_deadline_miss: 14.97172039925256
  w_latency: 0.4679990862742022
  w_energy: 0.5320009137257977
