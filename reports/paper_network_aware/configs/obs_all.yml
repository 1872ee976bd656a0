# MAPPO at its defaults with the three observation options on (docs/simulator.md#observation-options): the head
# chunk's size and expected compute and upload times, the steps left, the chunks the battery can still compute.
# The default reward. Rerun:
#   python experiments/ablation.py --scenario paper_network_aware --methods reports/paper_network_aware/configs/obs_all.yml --seeds 0-2 --out runs/obs_study --compare-to none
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
  obs_head_chunk: true
  obs_steps_left: true
  obs_battery_chunks: true
