# TRPO with rllab's LinearFeatureBaseline: ridge regression of Q on [s, s^2, t, t^2, t^3, 1]
# fitted on the current batch (the parametric peer the thesis asks for at the end of 3.2).
defaults:
  - baseline_schema
  - _self_

name: linear
baseline: linear
batch_steps: 5000
delta: 0.01
