"""hrl_trpo's Hydra sweepers: the grid of ``-m`` (Hydra's basic sweeper, checking each family of
seeds once) and Bayesian search (TPE, Optuna) with seed-averaged trials."""
