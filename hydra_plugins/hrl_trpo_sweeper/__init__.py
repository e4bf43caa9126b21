"""hrl_trpo's Hydra sweeper: Bayesian search (TPE, Optuna) with seed-averaged trials."""
