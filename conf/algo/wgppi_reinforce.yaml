# REINFORCE with WGPPI (thesis 3.3, Alg. 2), beyond the thesis: eq. 3.9's gradient of the last 50
# batches, weighted by softmax(-500 d), in its Adam step. Defaults: hrl_trpo/config.py (WGPPIReinforceConfig).
defaults:
  - wgppi_reinforce_schema
  - _self_
