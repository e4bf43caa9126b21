# @package _global_
# Thesis Fig. 3.2: WGPPI vs vanilla TRPO on CartPole-v0, "updated once the collected trajectory has more
# than 100 time steps", beta = 500, delta = 0.001, gradient memory 50; 50 paired seeds [reading].
#   python -m hrl_trpo -m experiment=fig3_2 hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: cartpole

iterations: 500
algo:
  batch_steps: 100
  delta: 0.001

hydra:
  sweeper:
    params:
      algo: vanilla,wgppi
      seed: range(50)
