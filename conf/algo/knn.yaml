# TRPO with the KNN baseline (thesis 3.2, eq. 3.6): b(s_t) = sum_i softmax(-alpha d)_i Q_i over the
# k nearest batch states (Euclidean, raw state space), the sample itself included by default.
defaults:
  - baseline_schema
  - _self_

name: knn
baseline: knn
k: 50
alpha: 10.0
leave_one_out: false   # [reading] the thesis includes the sample itself; true drops it
batch_steps: 5000
delta: 0.01
