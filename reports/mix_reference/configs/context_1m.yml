# IPPO on the mixture of the ten reference presets at 1 000 000 env steps (budget_1m.yml) with the context
# observation on (docs/simulator.md#observation-options): each drone also sees the one-hot of the preset the
# episode plays. Rerun:
#   python experiments/ablation.py --scenario mix:reference --methods reports/mix_reference/configs/context_1m.yml --seeds 0-4 --out runs/context_study --compare-to none
method: ippo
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
  env_steps: 1000000     # simulator steps (all drones act once), summed over env copies
  reward_mode: own     # team | own
env_overrides:
  obs_context: true
