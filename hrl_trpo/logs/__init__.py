"""Run records: the MCAP log, the per-iteration recorder and provenance."""

METRICS_FILE = "metrics.mcap"
"""A run's log in its directory (kept here, free of heavy imports, for every module that
looks for one)."""

ERROR_FILE = "error.txt"
"""A failed sweep job's traceback, in its own directory."""
