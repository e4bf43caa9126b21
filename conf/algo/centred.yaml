# Advantage-centred TRPO, A = Q - mean(Q): README "Adding an algorithm".
defaults:
  - centred_schema
  - _self_
