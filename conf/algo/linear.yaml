# TRPO with rllab's linear feature baseline. Defaults: hrl_trpo/config.py (LinearConfig).
defaults:
  - linear_schema
  - _self_
