# @package _global_
# Bayesian search (TPE) over WGPPI's beta, gradient memory and delta on CartPole-v0 at batch 100
# (Fig. 3.2's setting), each trial the mean AUC over 5 seeds; the thesis's values (beta 500,
# memory 50, delta 1e-3) are the baseline the best is compared with on fresh seeds.
#   python -m hrl_trpo -m experiment=tune_wgppi hydra.sweeper.n_trials=30
# The same command continues the search (the study is runs/search/tune_wgppi/study.db).
defaults:
  - override /algo: wgppi
  - override /env: cartpole
  - override /hydra/sweeper: search

iterations: 500

hydra:
  sweep:
    dir: runs/search/tune_wgppi
  sweeper:
    n_trials: 30
    seeds: 5
    fresh_seeds: 20
    params:
      algo.beta: tag(log, interval(5, 50000))
      algo.memory: range(1, 101)
      algo.delta: tag(log, interval(0.0001, 0.01))
