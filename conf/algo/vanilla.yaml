# Practical vanilla TRPO (thesis Alg. 1): Monte Carlo Q, no baseline, mean-KL trust region.
defaults:
  - trpo_schema
  - _self_

name: vanilla
batch_steps: 5000
delta: 0.01
gamma: 0.99          # [reading] rllab's default; the thesis does not give gamma
cg_iters: 10
cg_damping: 1.0e-5
backtrack_ratio: 0.8
max_backtracks: 15
advantage_norm: none # A = Q, as "vanilla TRPO without baseline"
