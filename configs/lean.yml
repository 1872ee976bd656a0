# An example configuration row (docs/ablation.md#configuration-rows): MAPPO with half-width networks.
# python experiments/ablation.py --methods default,configs/lean.yml trains the row mappo+lean beside mappo.
method: mappo
default:
  actor_net: [64, 64]
  critic_net: [128, 128]
