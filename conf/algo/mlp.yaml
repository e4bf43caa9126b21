# TRPO with a small value network (tanh 32-32, L-BFGS, warm-started) fitted on the batch's Q.
defaults:
  - baseline_schema
  - _self_

name: mlp
baseline: mlp
batch_steps: 5000
delta: 0.01
