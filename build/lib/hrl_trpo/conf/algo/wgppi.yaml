# WGPPI-TRPO (thesis 3.3, Alg. 2): beta = 500, memory = 50, symmetric KL (eq. 3.8), batch 100,
# delta = 0.001; algo.baseline=knn|linear|mlp adds a baseline. Defaults: hrl_trpo/config.py (WGPPIConfig).
defaults:
  - wgppi_schema
  - _self_
