"""hrl_trpo's Hydra launchers: seed groups trained together, through joblib or submitit."""
