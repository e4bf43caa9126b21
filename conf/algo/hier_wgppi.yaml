# WGPPI-hierarchical TRPO (thesis Alg. 4): o ~ pi_phi(o|s) then a ~ pi_theta_o(a|s) every step;
# at each episode end every (s, a, Q_t) joins its option's buffer and every (s, o, Q_t) the gating
# buffer; a buffer holding >= sub_buffer (gate_buffer) samples triggers a WGPPI-TRPO step of its
# policy and is emptied. Each of the K + 1 policies keeps its own gradient memory.
# Fig. 4.2's caption: 2 options, buffers 100 / 50, delta 1e-3 for both, memory 50, beta 50.
defaults:
  - hier_schema
  - _self_

name: hier_wgppi
options: 2
sub_buffer: 100
gate_buffer: 50
delta: 0.001
delta_sub: ${.delta}     # the sub-policies' trust region
delta_option: ${.delta}  # the gating network's
memory: 50
beta: 50.0               # the caption's "alpha size of 50" [reading: the WGPPI beta]
distance: symmetric_kl   # or jensen_shannon | total_variation (the gating network is categorical)
batch_steps: 100         # [reading] one /iteration record per >= 100 steps: as many steps and, on
                         # average, as many sub-policy updates as one Alg. 3 outer step
prune_threshold: 0.0     # > 0: prune options whose mean pi(o|s) falls below it (thesis ch. 5)
prune_min_updates: 10    # ... but only after this many gating updates
