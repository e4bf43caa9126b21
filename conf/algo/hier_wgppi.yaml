# WGPPI-hierarchical TRPO (thesis Alg. 4, Fig. 4.2): 2 options, buffers 100 / 50, delta 1e-3 for
# both, memory 50, beta 50 (the caption's "alpha size of 50" [reading]); one /iteration record per
# >= record_steps = 100 steps. Defaults: hrl_trpo/config.py (HierWGPPIConfig).
defaults:
  - hier_wgppi_schema
  - _self_
