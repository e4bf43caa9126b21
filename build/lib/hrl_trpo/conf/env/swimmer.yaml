# Swimmer-v5 (MuJoCo; the thesis used gym's Swimmer-v1)
defaults:
  - env_schema
  - _self_

id: Swimmer-v5
