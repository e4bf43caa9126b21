# @package algo
# Puddle world: >= 1000 steps per batch (outer step for hier), as every method of the preset.
m_counts: steps
batch_steps: 1000
