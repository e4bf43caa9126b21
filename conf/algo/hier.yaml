# Vanilla hierarchical TRPO (thesis Alg. 3): 2 options, M = 5 whole episodes per outer step (the
# pseudo-code counts episodes; M = 5 is a reading; algo.m_counts=steps: M = batch_steps steps),
# a gating update every N = 50 outer steps on (s_0, o, first episode's Q) [reading].
# Defaults: hrl_trpo/config.py (HierConfig).
defaults:
  - hier_schema
  - _self_
