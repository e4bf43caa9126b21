# @package _global_
# Bayesian search (TPE) over the KNN baseline's k and alpha on CartPole-v0 at batch 5000
# (Fig. 3.1's setting), each trial the mean AUC over 3 seeds; the thesis's values (k 50,
# alpha 10) are the baseline the best is compared with on fresh seeds.
#   python -m hrl_trpo -m experiment=tune_knn hydra.sweeper.n_trials=30
defaults:
  - override /algo: knn
  - override /env: cartpole
  - override /hydra/sweeper: search

iterations: 50

hydra:
  sweep:
    dir: runs/search/tune_knn
  sweeper:
    n_trials: 30
    seeds: 3
    fresh_seeds: 10
    params:
      algo.k: range(5, 201)
      algo.alpha: tag(log, interval(0.1, 1000))
