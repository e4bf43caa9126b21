# Vanilla TRPO (Alg. 1): A = Q, no baseline. Every default lives in hrl_trpo/config.py (VanillaConfig).
defaults:
  - vanilla_schema
  - _self_
