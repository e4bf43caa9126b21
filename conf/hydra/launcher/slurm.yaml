# Slurm through submitit: one array task per seed group (the seeds of one configuration trained
# together in one process), one CPU each (no GPU is ever needed). Extends our `groups_slurm`,
# which takes every key of the submitit plugin's `submitit_slurm` plus `group_size`;
# `hydra/launcher=submitit_slurm` runs one seed per task instead.
# Example (Fig. 3.1's 300 runs on partition "cpu", 25 seeds per task, at most 100 tasks at once):
#   python -m hrl_trpo -m experiment=fig3_1 hydra/launcher=slurm \
#     hydra.launcher.partition=cpu hydra.launcher.group_size=25 hydra.launcher.array_parallelism=100
defaults:
  - groups_slurm
  - _self_

timeout_min: 240
cpus_per_task: 1
mem_gb: 4
nodes: 1
tasks_per_node: 1
