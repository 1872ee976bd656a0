# Tuned by hpo/tune_reward.py: study 'mappo_paper_network_aware_mo', trial 28 (completion_rate=34.09, battery_usage=50.8).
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
  reward_local: 10.445589091571627
  penalty_slow_drone: 2.769849821324021
  delay_coef: 1.437376896694347
  delay_cap: 5.763924510249279
  reward_offload: 8.420885190878174
  priority_coef: 3.1117043045345993
  wait_coef: 0.23302010847764856
  cloud_cost: 1.364186906621029
  penalty_transfer_failed: 8.526256967372529
  penalty_invalid: 0.919354596925317
  queue_coef: 0.16825798927067218
  battery_coef: 0.1621151018694309
  penalty_battery_empty: 15.610313112545947
  reward_task_complete: 32.05161196708779
  penalty_deadline_miss: 30.9749381763622
  w_latency: 0.2787121722080942
  w_energy: 0.7212878277919058
