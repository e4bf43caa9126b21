# @package _global_
# Thesis Fig. 3.4: WGPPI vs vanilla TRPO on Acrobot-v1, "updated once the collected trajectory has more
# than 200 time steps", beta = 500, delta = 0.001, gradient memory 50; 50 paired seeds [reading].
#   python -m hrl_trpo -m experiment=fig3_4 hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: acrobot

iterations: 500
algo:
  batch_steps: 200
  delta: 0.001

hydra:
  sweeper:
    params:
      algo: vanilla,wgppi
      seed: range(50)
