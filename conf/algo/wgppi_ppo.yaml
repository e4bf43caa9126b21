# PPO (eq. 2.15) with WGPPI (thesis 3.3, Alg. 2), beyond the thesis: each minibatch step adds the
# last 50 batches' clipped surrogates, weighted by softmax(-500 d). Defaults: hrl_trpo/config.py (WGPPIPPOConfig).
defaults:
  - wgppi_ppo_schema
  - _self_
