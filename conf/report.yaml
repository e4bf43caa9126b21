# Primary config of the report stage: python -m hrl_trpo.report sweep_dirs=[DIR,...] name=NAME
# writes reports/NAME/report.md and its figures. Schema: hrl_trpo/report/config.py.
defaults:
  - report_schema
  - override hydra/job_logging: stdout   # log to the console only: no log file anywhere
  - _self_

sweep_dirs: ???          # sweep roots, parents of sweeps, or single runs (one path or a list)
name: report             # the report's name
out_dir: reports/${name} # where report.md, its figures and exports go (relative to the cwd)
figure: auto             # auto: each run's experiment=... override; or fig2_3, fig3_1, ...
export: none             # none | csv | parquet: the tidy per-iteration table and the run list
incomplete: exclude      # salvaged/incomplete runs: exclude, or truncate (panel cut to shortest)
threshold: null          # iterations-to-threshold for every env; null: thresholds below
thresholds:              # per env: the gym "solved" levels
  CartPole-v0: 195.0
  CartPole-v1: 475.0
  Acrobot-v1: -100.0
  Swimmer-v5: 360.0
band: sd                 # curves' bands: sd (mean ± 1 sd, clipped to return_bounds where known), raw (never clipped), ci (bootstrap CI of the mean); clipped = sd
return_bounds:           # per env: the least and the most an episode can return (the sd band's clip)
  CartPole-v0: [0.0, 200.0]
  CartPole-v1: [0.0, 500.0]
  Acrobot-v1: [-500.0, 0.0]
last_fraction: 0.1       # final performance = mean over the last 10% of iterations
bootstrap_resamples: 2000
confidence: 0.95
alpha: 0.05              # the family-wise level of each claim's tests
sequential: true         # claims tested at looks (thesis seeds, then 50, 100), alpha spent over them
seed: 0                  # of the bootstrap
workers: 1               # processes reading runs (0: one per core); 1 reads 50 x 1000 in ~2 s
objective: auc           # grid sweeps: the metric by swept value (auc, final, iters_to_threshold, steps_to_threshold)

hydra:
  job:
    name: hrl_trpo_report
    chdir: false
  run:
    dir: .                 # Hydra itself writes nothing: no .hydra/, no log file, no runs/
  output_subdir: null
