"""Run records: the MCAP log, the per-iteration recorder and provenance."""
