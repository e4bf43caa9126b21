# REINFORCE (thesis 2.2.1), beyond the thesis: one full-batch Adam step on mean[log pi * A] per
# batch; algo.baseline=knn|linear|mlp adds a baseline. Defaults: hrl_trpo/config.py (ReinforceConfig).
defaults:
  - reinforce_schema
  - _self_
