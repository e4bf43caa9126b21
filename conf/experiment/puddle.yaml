# @package _global_
# Puddle world (not in the thesis; the hierarchical task its chapter 4 motivates): vanilla TRPO,
# TRPO with the KNN baseline, hierarchical (Alg. 3) and WGPPI-hierarchical (Alg. 4) TRPO, 2
# options, 10 paired seeds. One algo.delta = 0.01 sets every trust region (delta_sub and
# delta_option default to it); each iteration has >= 1000 steps. Measured: one knn run (seed 0)
# reaches the goal in ~36 steps by iteration 60; at 40 iterations (6 seeds) the final returns
# are vanilla -154 ± 91, knn -174 ± 65, hier -229 ± 25, hier_wgppi -279 ± 150.
#   python -m hrl_trpo -m experiment=puddle hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: puddle

iterations: 100  # >= 1000 steps per iteration: conf/experiment_algo/puddle/<algo>.yaml
algo:
  delta: 0.01

hydra:
  sweeper:
    params:
      algo: vanilla,knn,hier,hier_wgppi
      seed: range(10)
