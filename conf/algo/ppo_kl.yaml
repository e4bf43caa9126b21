# PPO with the adaptive KL penalty (eq. 2.14), beyond the thesis: the coefficient halved or doubled
# after each batch against a target KL. Defaults: hrl_trpo/config.py (PPOKLConfig).
defaults:
  - ppo_kl_schema
  - _self_
