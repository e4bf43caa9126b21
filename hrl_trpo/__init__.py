"""hrl_trpo: TRPO, KNN-baseline, WGPPI and hierarchical TRPO (Wang, MPhil thesis 2017).

``hrl_trpo.train``, ``hrl_trpo.sweep`` and ``hrl_trpo.load`` are the Python API
(:mod:`hrl_trpo.api`, docs/api.md), imported on first use so that ``import hrl_trpo`` loads
neither torch, Hydra nor pandas.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["Run", "UserError", "load", "sweep", "train"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from hrl_trpo import api

        return getattr(api, name)
    raise AttributeError(f"module 'hrl_trpo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
