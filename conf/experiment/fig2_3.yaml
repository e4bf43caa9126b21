# @package _global_
# Thesis Fig. 2.3: vanilla TRPO, Gaussian MLP policy (10 tanh units), Swimmer, 10 runs.
# "updated after every 10000 time steps", delta = 0.01. (Thesis: Swimmer-v1; here Swimmer-v5.)
# 1000 iterations: the thesis's own gym upload (Fig. 2.4) ran 10,000 episodes of Swimmer, i.e.
# 1000 iterations of 10,000 steps (1e8 env steps for the 10 runs: hours on 2 cores).
#   python -m hrl_trpo -m experiment=fig2_3
defaults:
  - override /algo: vanilla
  - override /env: swimmer

iterations: 1000
algo:
  batch_steps: 10000  # delta 0.01 and 10 hidden units are the defaults

hydra:
  sweeper:
    params:
      seed: range(10)
