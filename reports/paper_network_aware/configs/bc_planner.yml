# MAPPO at its defaults, its actor first cloned from the planner (docs/training.md#behaviour-cloning): the planner
# (horizon 20, kpi objective, weight 0.5, as its Table III row) plays 20 episodes on training seeds of the run, the
# actor is fitted to its decisions by cross-entropy and the critic to those episodes' discounted returns, then PPO
# trains for the paper budget. The default reward and observation. Rerun:
#   python experiments/ablation.py --scenario paper_network_aware --methods reports/paper_network_aware/configs/bc_planner.yml,reports/paper_network_aware/configs/bc_planner_actor.yml --seeds 0-2 --jobs 2 --out runs/bc_study --compare-to none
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
imitation:
  bc_teacher: planner
  bc_episodes: 20
  bc_epochs: 50
  bc_lr: 1.0e-3
  bc_value: true
