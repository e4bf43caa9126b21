# @package _global_
# Puddle world (not in the thesis; the hierarchical task its chapter 4 motivates): vanilla TRPO,
# TRPO with the KNN baseline, hierarchical (Alg. 3) and WGPPI-hierarchical (Alg. 4) TRPO, 2
# options, 10 paired seeds. One algo.delta = 0.01 sets every trust region (delta_sub and
# delta_option default to it); each iteration has >= 1000 steps. Its results:
# docs/reproduction.md.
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
