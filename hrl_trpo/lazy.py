"""torch, imported on its first use rather than with the package: a run whose policy steps in
closed form (a linear softmax, :mod:`hrl_trpo.core.softmax_trpo`) never uses it, and its import
is most of a process's start. Every module of the package takes ``torch`` from here
(``torch = lazy_torch()``), the standard library's :class:`importlib.util.LazyLoader` behind it.
Also: a package's one compiled module loaded without the package's other imports
(:func:`extension`).
"""

from __future__ import annotations

import gc
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

_threads: list[int] = []  # the count set_threads asked for before torch was loaded
_made: list[ModuleType] = []  # the lazy module, if this module made one
_loaded: list[bool] = []  # torch's import, once the lazy module made here has run it


class _TorchLoader(importlib.abc.Loader):
    """torch's own loader, run with the collector paused and its objects then frozen (as
    :func:`hrl_trpo.sweeps.launch.load_training` imports), then its intra-op thread count set as
    :func:`set_threads` asked."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: Any) -> ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__.loader = module.__loader__ = self.loader  # type: ignore[union-attr]
        collecting = gc.isenabled()
        gc.disable()  # as load_training imports: torch's import would set off full collections
        try:
            self.loader.exec_module(module)
        finally:
            gc.freeze()
            if collecting:
                gc.enable()
        _loaded.append(True)
        if _threads:
            module.set_num_threads(_threads[-1])


def lazy_torch() -> ModuleType:
    """The ``torch`` module: itself once imported, else one that imports it on its first
    attribute (an ``import torch`` elsewhere does too)."""
    if "torch" in sys.modules:
        return sys.modules["torch"]
    spec = importlib.util.find_spec("torch")
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError("No module named 'torch'")
    spec.loader = importlib.util.LazyLoader(_TorchLoader(spec.loader))
    module = importlib.util.module_from_spec(spec)
    sys.modules["torch"] = module
    spec.loader.exec_module(module)
    _made.append(module)
    return module


def torch_loaded() -> bool:
    """Whether torch has been imported (no value can be a tensor otherwise); asking does not
    import it."""
    return "torch" in sys.modules and (bool(_loaded) or not _made)


def set_threads(n: int) -> None:
    """torch's intra-op thread count: now if torch is loaded, else as soon as it is."""
    if torch_loaded():
        sys.modules["torch"].set_num_threads(n)
    else:
        _threads[:] = [n]


def is_tensor(x: object) -> bool:
    """Whether ``x`` is a torch tensor; asking does not import torch (none is, before)."""
    return torch_loaded() and isinstance(x, sys.modules["torch"].Tensor)


def as_array(theta: Any) -> np.ndarray:
    """Parameters as a numpy array (a tensor's own storage, detached), without importing torch
    for an array."""
    return theta.detach().numpy() if is_tensor(theta) else np.asarray(theta)


def like(template: Any, theta: Any) -> Any:
    """``theta`` of ``template``'s kind: a tensor for a tensor (sharing the array's storage),
    else a numpy array. A step hands each run its parameters back as it gave them."""
    if not is_tensor(template):
        return as_array(theta)
    return theta if is_tensor(theta) else sys.modules["torch"].from_numpy(theta)


@dataclass
class SeededGenerator:
    """A run's torch generator, made (``torch.Generator().manual_seed(seed)``) on its first draw
    (:func:`generator_of`): a run that draws nothing from torch, a zero-initialised linear
    softmax with no MLP baseline, never imports it."""

    seed: int
    _made: Any = field(default=None, repr=False)

    def get(self) -> Any:
        if self._made is None:
            self._made = lazy_torch().Generator().manual_seed(self.seed)
        return self._made


def generator_of(generator: Any) -> Any:
    """The ``torch.Generator`` to draw from: ``generator``, or a :class:`SeededGenerator`'s."""
    return generator.get() if isinstance(generator, SeededGenerator) else generator


def extension(package: str, name: str) -> ModuleType:
    """The compiled module ``package.name``, loaded without running ``package``'s
    ``__init__`` when that is not imported yet, whose own imports can cost far more than the one
    module used. It is registered under its full name, so a later import of it (or of the
    package, if the package imports it) takes this module rather than loading it again."""
    found = importlib.util.find_spec(package)  # found, not imported (its parents are)
    if found is None:  # not installed, or its import blocked (None in sys.modules)
        raise ModuleNotFoundError(f"No module named {package!r}")
    full = f"{package}.{name}"
    if full in sys.modules:
        return sys.modules[full]
    if package in sys.modules:
        return importlib.import_module(full)
    spec = importlib.machinery.PathFinder.find_spec(full, found.submodule_search_locations)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {full!r}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[full] = module
    return module
