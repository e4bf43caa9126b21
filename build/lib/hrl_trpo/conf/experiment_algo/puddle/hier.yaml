# @package algo
# Puddle world: >= 1000 steps per batch (outer step for hier).
batch_steps: 1000
