"""Environments: construction from the config, puddle world, and whole-episode sampling."""
