# @package _global_
# The default small end-to-end experiment: vanilla TRPO on CartPole-v0, 3 paired seeds.
#   python -m hrl_trpo -m experiment=demo hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: cartpole

iterations: 30  # batch 5000, delta 0.01: the vanilla defaults

hydra:
  sweeper:
    params:
      seed: range(3)
