# @package _global_
# WGPPI with REINFORCE, beyond the thesis. Chapter 3 calls its variance reduction "equally
# applicable to ... REINFORCE, TRPO or PPO" and tests it with TRPO only. WGPPI (memory 50, beta =
# 500, symmetric KL) against plain REINFORCE (thesis 2.2.1) on Figs. 3.2-3.4's settings: batches of
# more than 100 steps on CartPole-v0, 250 on CartPole-v1, 200 on Acrobot-v1
# (conf/experiment_env/beyond_reinforce_wgppi/<env>.yaml), 500 iterations, 50 paired seeds. How
# WGPPI enters the step: algo.wgppi_reading (docs/readings.md).
#   python -m hrl_trpo -m experiment=beyond_reinforce_wgppi
defaults:
  - override /algo: reinforce

iterations: 500

hydra:
  sweeper:
    params:
      env: cartpole,cartpole_v1,acrobot
      algo: reinforce,wgppi_reinforce
      seed: range(50)
