# Trial 46 of the multi-objective study reports/hpo/mappo_paper_network_aware_mo (completion 8.0%,
# battery 21.2% at 200000 env steps, one training seed, env seeds 20000 + i): the front's least battery.
# Rerun: python experiments/ablation.py --scenario paper_network_aware --methods reports/paper_network_aware/configs/mo_t46_frugal.yml --out reports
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
  reward_local: 6.406284801657381
  penalty_slow_drone: 1.8758090612233387
  delay_coef: 1.2896489720606932
  delay_cap: 5.2950632462875244
  reward_offload: 13.440907383871815
  priority_coef: 1.6903651054577176
  wait_coef: 0.21308451877311813
  cloud_cost: 1.8850356819855945
  penalty_transfer_failed: 5.760593079286113
  penalty_invalid: 0.21610173939850896
  queue_coef: 0.4459593684485228
  battery_coef: 0.18644881553918566
  penalty_battery_empty: 3.0605618300552417
  reward_task_complete: 14.700617569730397
  penalty_deadline_miss: 26.853417002031854
  w_latency: 0.37325840798605403
  w_energy: 0.626741592013946
