# A scenario of your own (docs/extend.md): the reference scenario with a busy edge server and six drones.
name: busy_edge
preset: network_aware
n_drones: 6
repairs:
  edge_busy_prob: 0.3
