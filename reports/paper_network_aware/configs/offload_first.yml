# MAPPO trained to spend as little battery as it can: onboard compute pays little, uploads pay well, and the
# battery terms weigh 0.7 of eq. 3 (w_energy) at the top of the tuning range (battery_coef 2).
# Aimed at Edge-Only and Cloud-Only (6.4% completion at 18.5% battery). Rerun:
#   python experiments/ablation.py --scenario paper_network_aware --methods reports/paper_network_aware/configs/offload_first.yml --out reports
method: mappo
default:
  # rollout: n_envs env copies x n_steps simulator steps; each copy has N drone slots
  n_envs: 8
  n_steps: 128
  batch_size: 256       # minibatch, in agent-steps (slots)
  n_epochs: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.02
  vf_coef: 0.5
  max_grad_norm: 0.5
  actor_lr: 3.0e-4      # the algorithm learning_rate
  critic_lr: 5.0e-4     # applied as critic_lr / actor_lr on the critic parameter group
  lr_schedule: constant # constant | linear (both rates follow it)
  normalize_advantage: true
  normalize_value: true  # running mean/std of returns for the critic (MAPPO paper); without it the ~1e4 value loss dominates the shared grad-norm clip
  actor_net: [128, 128]
  critic_net: [256, 256]
  env_steps: 200000     # simulator steps (all drones act once), summed over env copies
  reward_mode: team     # team | own
env_overrides:
  reward_local: 4.0
  penalty_slow_drone: 4.0
  reward_offload: 16.0
  penalty_transfer_failed: 8.0
  battery_coef: 2.0
  penalty_battery_empty: 20.0
  w_latency: 0.3
  w_energy: 0.7
