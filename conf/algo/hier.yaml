# Vanilla hierarchical TRPO (thesis Alg. 3): 2 options, M = 100 steps per outer step [reading],
# a gating update every N = 50 outer steps on (s_0, o, first episode's Q) [reading].
# Defaults: hrl_trpo/config.py (HierConfig).
defaults:
  - hier_schema
  - _self_
