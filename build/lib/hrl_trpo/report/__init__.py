"""The report stage: load sweeps of runs, regenerate the thesis figures, test its claims.

``python -m hrl_trpo.report sweep_dirs=[runs/multirun/...] name=NAME`` writes
``reports/NAME/report.md`` with its figures; see :func:`hrl_trpo.report.build.make_report`.
"""
