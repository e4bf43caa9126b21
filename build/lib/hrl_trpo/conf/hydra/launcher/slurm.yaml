# Slurm through submitit: one array task per job, one CPU each (no GPU is ever needed).
# Extends the plugin's `submitit_slurm`; every key of that schema can be overridden.
# Example (Fig. 3.1's 300 runs on partition "cpu", at most 100 at once):
#   python -m hrl_trpo -m experiment=fig3_1 hydra/launcher=slurm \
#     hydra.launcher.partition=cpu hydra.launcher.array_parallelism=100
defaults:
  - submitit_slurm
  - _self_

timeout_min: 240
cpus_per_task: 1
mem_gb: 2
nodes: 1
tasks_per_node: 1
