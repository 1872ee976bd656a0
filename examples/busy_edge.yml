# A scenario of your own (docs/extend.md): the reference scenario with a busy edge server and a fleet of three drones.
name: busy_edge
preset: network_aware
n_drones: 3
repairs:
  edge_busy_prob: 0.3
