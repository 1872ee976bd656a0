train:
  method: ippo
  scenario: mix:reference
  env_steps: 1000000
  seed: 4
  run_dir: reports/mix_reference/runs/ippo+context_1m_s4/train
  n_envs: 8
  env_overrides:
    obs_context: true
  reward_mode: own
  hyperparams: {}
  hyperparams_file: reports/mix_reference/configs/context_1m.yml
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
  env_steps: 1000000
  reward_mode: own
