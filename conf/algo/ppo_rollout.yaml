# PPO on fixed-length rollouts as Stable-Baselines3 runs it (beyond the thesis; our PPO's
# external anchor): n_steps steps of every sub-env an iteration, GAE with a value net, sb3's
# MlpPolicy. Defaults: sb3's PPO, in hrl_trpo/config.py (PPORolloutConfig).
defaults:
  - ppo_rollout_schema
  - _self_
