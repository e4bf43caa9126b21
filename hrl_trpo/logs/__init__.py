"""Run records: the MCAP log, the per-iteration recorder and provenance."""

METRICS_FILE = "metrics.mcap"
"""A run's log in its directory (kept here, free of heavy imports, for every module that
looks for one)."""

DONE_FILE = "done.json"
"""Written beside a run's log once it is closed (:mod:`hrl_trpo.logs.done`): the run ended, with
its summary and the log's size and SHA-256, so damage to the log's end never makes a finished
run look killed."""

ERROR_FILE = "error.txt"
"""A failed sweep job's traceback, in its own directory."""
