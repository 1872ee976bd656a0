# mo_t2_efficient.yml (MAPPO with the tuned reward weights of trial 2, the most completion per battery of the
# multi-objective front) with its actor and critic first cloned from the planner, as bc_planner.yml does: does a
# reward that values completion more keep PPO near the planner's point? Evaluated under the default reward. Rerun:
#   python experiments/ablation.py --scenario paper_network_aware --methods reports/paper_network_aware/configs/bc_planner_t2.yml --seeds 0-2 --jobs 2 --out runs/bc_study --compare-to none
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
  reward_local: 10.672352075241184
  penalty_slow_drone: 3.6016224672107904
  delay_coef: 0.10016012474428285
  delay_cap: 3.7209931536865577
  reward_offload: 4.054582471439582
  priority_coef: 0.9155236764595901
  wait_coef: 0.05587806341330127
  cloud_cost: 4.11004654338743
  penalty_transfer_failed: 14.919186855766748
  penalty_invalid: 0.8230637392437042
  queue_coef: 0.07709723071910873
  battery_coef: 0.7789168944224181
  penalty_battery_empty: 5.680140495167314
  reward_task_complete: 71.46822054736617
  penalty_deadline_miss: 11.369379659896309
  w_latency: 0.6022805061070414
  w_energy: 0.3977194938929586
imitation:
  bc_teacher: planner
  bc_episodes: 20
  bc_epochs: 50
  bc_lr: 1.0e-3
  bc_value: true
