# Fig. 4.2's control arm: Alg. 4 exactly as algo=hier_wgppi but with plain TRPO steps (gradient
# memory 1). Defaults: hrl_trpo/config.py (HierWGPPIControlConfig).
defaults:
  - hier_wgppi_control_schema
  - _self_
