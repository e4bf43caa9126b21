# @package _global_
# Bayesian search (TPE) over WGPPI-hierarchical TRPO (Alg. 4) on CartPole-v0: the number of
# options, both deltas and both buffer sizes, each trial the mean AUC over 3 seeds; Fig. 4.2's
# values (2 options, deltas 1e-3, buffers 100 and 50) are the baseline on fresh seeds.
#   python -m hrl_trpo -m experiment=tune_hier hydra.sweeper.n_trials=30
defaults:
  - override /algo: hier_wgppi
  - override /env: cartpole
  - override /hydra/sweeper: search

iterations: 300

hydra:
  sweep:
    dir: runs/search/tune_hier
  sweeper:
    n_trials: 30
    seeds: 3
    fresh_seeds: 10
    params:
      algo.options: range(1, 5)
      algo.delta_sub: tag(log, interval(0.0001, 0.01))
      algo.delta_option: tag(log, interval(0.0001, 0.01))
      algo.sub_buffer: range(20, 401)
      algo.gate_buffer: range(10, 201)
