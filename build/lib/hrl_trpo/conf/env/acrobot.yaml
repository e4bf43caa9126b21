# Acrobot-v1 (500-step limit)
defaults:
  - env_schema
  - _self_

id: Acrobot-v1
