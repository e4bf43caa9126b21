# @package _global_
# Thesis Fig. 3.1: KNN baseline vs vanilla TRPO on CartPole-v0, CartPole-v1 and Acrobot-v1.
# "updated after every 5000 time steps, k = 50, alpha = 10, delta = 0.01", 50 paired seeds.
#   python -m hrl_trpo -m experiment=fig3_1 hydra/launcher=joblib
defaults:
  - override /algo: vanilla

iterations: 100
# batch 5000, delta 0.01, k 50, alpha 10: the vanilla and knn defaults

hydra:
  sweeper:
    params:
      env: cartpole,cartpole_v1,acrobot
      algo: vanilla,knn
      seed: range(50)
