# PPO with the clipped objective (eq. 2.15, epsilon 0.2), beyond the thesis: 10 Adam epochs of
# minibatches of 64 states per batch. Defaults: hrl_trpo/config.py (PPOConfig).
defaults:
  - ppo_schema
  - _self_
