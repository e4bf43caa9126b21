# CartPole-v0 (200-step limit)
defaults:
  - env_schema
  - _self_

id: CartPole-v0
