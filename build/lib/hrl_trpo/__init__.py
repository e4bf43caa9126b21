"""hrl_trpo: TRPO, KNN-baseline, WGPPI and hierarchical TRPO (Wang, MPhil thesis 2017)."""

__version__ = "0.1.0"
