# TRPO with a tanh 32-32 value-network baseline. Defaults: hrl_trpo/config.py (MLPConfig).
defaults:
  - mlp_schema
  - _self_
