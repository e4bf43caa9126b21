# @package _global_
# The KNN baseline with PPO, beyond the thesis. Chapter 3 calls its variance reduction "equally
# applicable to ... REINFORCE, TRPO or PPO" and tests it with TRPO only. The KNN baseline (k = 50,
# alpha = 10) against plain PPO (clipped objective, eq. 2.15) on Fig. 3.1's setting: CartPole-v0,
# CartPole-v1 and Acrobot-v1, batches of 5000 steps, 100 iterations, 50 paired seeds. The step's own
# settings are algo=ppo's defaults (hrl_trpo/config.py).
#   python -m hrl_trpo -m experiment=beyond_ppo_knn
defaults:
  - override /algo: ppo

iterations: 100
# batch 5000, k 50, alpha 10: the first-order defaults

hydra:
  sweeper:
    params:
      env: cartpole,cartpole_v1,acrobot
      algo.baseline: none,knn
      seed: range(50)
