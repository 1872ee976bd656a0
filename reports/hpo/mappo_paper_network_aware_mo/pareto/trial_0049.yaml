# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 49 (completion_rate=23.99, battery_usage=38.86).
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
  reward_local: 10.666712872615953
  penalty_slow_drone: 2.3062215368660857
  delay_coef: 1.2113765427916032
  delay_cap: 5.122762380115637
  reward_offload: 12.954748407794325
  priority_coef: 2.565754537276008
  wait_coef: 0.2566274164980845
  cloud_cost: 3.6586531993391302
  penalty_transfer_failed: 5.885653920598418
  penalty_invalid: 1.904083211202137
  queue_coef: 0.47555579938742093
  battery_coef: 0.42955846328759345
  penalty_battery_empty: 8.91127615480373
  reward_task_complete: 19.11986194023759
  penalty_deadline_miss: 16.90804006330198
  w_latency: 0.4841848382365467
  w_energy: 0.5158151617634533
