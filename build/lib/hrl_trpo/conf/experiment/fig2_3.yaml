# @package _global_
# Thesis Fig. 2.3: vanilla TRPO, Gaussian MLP policy (10 tanh units), Swimmer, 10 runs.
# "updated after every 10000 time steps", delta = 0.01. (Thesis: Swimmer-v1; here Swimmer-v5.)
#   python -m hrl_trpo -m experiment=fig2_3 hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: swimmer

iterations: 200
algo:
  batch_steps: 10000  # delta 0.01 and 10 hidden units are the defaults

hydra:
  sweeper:
    params:
      seed: range(10)
