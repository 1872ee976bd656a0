# Hyperparameters of examples/methods.py:a2c (docs/extend.md), in the format of fv_sb3/marl/hyperparams/<method>.yml.
# The suite reads n_envs, n_steps, env_steps and reward_mode itself; every key goes to the factory.
default:
  n_envs: 8
  n_steps: 16            # A2C's short rollouts: 8 copies x 4 drones x 16 steps = 512 SB3 timesteps per update
  env_steps: 200000
  reward_mode: team
  learning_rate: 7.0e-4
  gamma: 0.99
  gae_lambda: 1.0
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  actor_net: [128, 128]
  critic_net: [256, 256]
