# @package algo
# Puddle world: one /iteration record per >= 1000 steps, as the other methods' batches.
record_steps: 1000
