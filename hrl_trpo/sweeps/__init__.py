"""Sweeps: seed groups launched together, the hyperparameter search and its objective, and the
status of a sweep directory."""
