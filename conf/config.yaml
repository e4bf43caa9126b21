# Primary config. Pick options with algo=..., env=..., experiment=...; see README.md.
defaults:
  - base_config
  - algo: vanilla
  - env: cartpole
  - _self_
  - experiment: null
  # what a preset sets for one algorithm of its sweep only: experiment_algo/<preset>/<algo>.yaml
  - optional experiment_algo@algo: ${experiment}/${algo}
  # what a preset sets for one env of its sweep only: experiment_env/<preset>/<env>.yaml
  - optional experiment_env@algo: ${experiment}/${env}
  # -m trains the seeds of each configuration together, one process per core (README: Sweeps)
  - override hydra/launcher: groups
  - override hydra/help: hrl_trpo

seed: 0
iterations: 100
torch_threads: 1            # per job: sweeps run one job per core
progress_interval_s: 10.0   # at most one progress line this often (single runs only)

hydra:
  callbacks:
    guard:  # checks every value and claims the run or sweep directory before Hydra writes
      _target_: hrl_trpo.app.callbacks.RunGuard
  job:
    name: hrl_trpo
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        # not in job directory names: keys that never change results (a resume keeps its dirs)
        exclude_keys: [experiment, hydra.launcher.n_jobs, resume, checkpoint_interval_s,
          progress_interval_s]
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${uid:}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}_${uid:}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
