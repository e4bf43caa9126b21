"""The maths: policies, the trust-region step, returns, baselines, policy distances, WGPPI's
gradient memory and the hierarchical policy. Pure functions of tensors; no env, no config."""
