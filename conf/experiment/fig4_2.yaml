# @package _global_
# Thesis Fig. 4.2: WGPPI-hierarchical (Alg. 4) vs vanilla hierarchical TRPO (Alg. 3), CartPole-v0,
# 25 paired seeds. Caption: 2 options, sub-policy buffer 100, gating buffer 50, delta 1e-3 for
# both, gradient memory 50, "alpha" (beta) 50. Alg. 3 [reading]: M = 5 whole episodes per outer
# step (the pseudo-code counts episodes), N = 50 outer steps per gating update. Iterations
# [reading]: docs/readings.md.
# Three arms: Alg. 3 (hier, the thesis's), Alg. 4 (hier_wgppi, the thesis's) and Alg. 4 with plain
# TRPO steps (hier_wgppi_control: gradient memory 1), the control that isolates what WGPPI does:
# Alg. 3 and Alg. 4 also differ in how options are drawn and when each policy updates.
#   python -m hrl_trpo -m experiment=fig4_2
defaults:
  - override /algo: hier
  - override /env: cartpole

# Every caption value is the hier / hier_wgppi schemas' default (hrl_trpo/config.py).
iterations: 1000

hydra:
  sweeper:
    params:
      algo: hier,hier_wgppi,hier_wgppi_control
      seed: range(25)
