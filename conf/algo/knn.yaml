# TRPO with the KNN baseline (thesis 3.2, eq. 3.6): k = 50, alpha = 10, the sample itself included
# [reading]; algo.leave_one_out=true drops it. Defaults: hrl_trpo/config.py (KNNConfig).
defaults:
  - knn_schema
  - _self_
