# @package _global_
# Puddle world (not in the thesis; the hierarchical task its chapter 4 motivates): vanilla TRPO
# vs hierarchical (Alg. 3) vs WGPPI-hierarchical (Alg. 4), 2 options, 10 paired seeds.
# Every method updates after >= 100 steps with delta 1e-3 (vanilla's delta; the hierarchical
# ones use their delta_sub = delta_option = 1e-3), so vanilla is exactly Alg. 3 with one option.
# Only keys every algo schema has may be set here. Iterations: measured on one seed, all three
# curves are flat from ~80 iterations on.
#   python -m hrl_trpo -m experiment=puddle hydra/launcher=joblib
defaults:
  - override /algo: vanilla
  - override /env: puddle

iterations: 400
algo:
  batch_steps: 100
  delta: 0.001

hydra:
  sweeper:
    params:
      algo: vanilla,hier,hier_wgppi
      seed: range(10)
