# WGPPI-TRPO (thesis 3.3, Alg. 2): g = sum_j softmax(-beta d_nj) g_j over the last `memory`
# batches' raw gradients, d = symmetric KL of eq. 3.7/3.8; then the usual CG step and line search
# on the current batch. Composes with any baseline: algo=wgppi algo.baseline=knn.
defaults:
  - wgppi_schema
  - _self_

name: wgppi
baseline: none
beta: 500.0
memory: 50
distance: symmetric_kl   # or jensen_shannon | total_variation | wasserstein2 (Gaussian only)
batch_steps: 100
delta: 0.001
