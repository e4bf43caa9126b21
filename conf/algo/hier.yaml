# Vanilla hierarchical TRPO (thesis Alg. 3): per outer step draw o ~ pi_phi(o|s_0) once, play
# sub-policy o for whole episodes until >= batch_steps steps, TRPO-update it (delta_sub); every
# outer_steps outer steps TRPO-update the gating network on the option choices (delta_option).
# One /iteration record per outer step. A = Q (Monte Carlo, no baseline), as in vanilla TRPO.
defaults:
  - hier_schema
  - _self_

name: hier
options: 2
batch_steps: 100         # [reading] M counts steps; Fig. 4.2's sub-policy buffer of 100
outer_steps: 50          # [reading] N: the gating batch holds 50 choices (Fig. 4.2's gate buffer)
option_choice: first_episode  # [reading] one choice per outer step: (s_0, o, first episode's Q);
                              # every_episode: each episode start of the outer step is a choice
delta: 0.001
delta_sub: ${.delta}     # the sub-policies' trust region
delta_option: ${.delta}  # the gating network's
prune_threshold: 0.0     # > 0: prune options whose mean pi(o|s) falls below it (thesis ch. 5)
prune_min_updates: 10    # ... but only after this many gating updates
