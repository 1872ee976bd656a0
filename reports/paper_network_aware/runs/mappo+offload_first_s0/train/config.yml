train:
  method: mappo
  scenario: paper_network_aware
  env_steps: 200000
  seed: 0
  run_dir: reports/paper_network_aware/runs/mappo+offload_first_s0/train
  n_envs: 8
  env_overrides:
    reward_local: 4.0
    penalty_slow_drone: 4.0
    reward_offload: 16.0
    penalty_transfer_failed: 8.0
    battery_coef: 2.0
    penalty_battery_empty: 20.0
    w_latency: 0.3
    w_energy: 0.7
  reward_mode: team
  hyperparams: {}
  hyperparams_file: reports/paper_network_aware/configs/offload_first.yml
  eval_freq: 20000
  eval_episodes: 10
  eval_seed_base: 10000
  final_eval: false
  checkpoint_freq: 50000
  backend: native
  device: cpu
  torch_threads: 1
  fast: true
  progress_bar: false
  tensorboard: true
  verbose: 0
hyperparams:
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
