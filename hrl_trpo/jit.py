"""numba's ``njit`` as the package compiles with it: with its on-disk cache, and numba's BLAS
loaded without the rest of ``scipy.linalg``.

numba's first compile or cached dispatch in a process checks for a BLAS by importing
``scipy.linalg.cython_blas`` (``numba.np.arraymath``), and Python imports a module's package
first: all of ``scipy.linalg``, most of that first dispatch's cost, paid by every process that
runs a kernel, though nothing compiled here calls a BLAS. :func:`compiled` loads that one module
alone first (:func:`hrl_trpo.lazy.extension`); it is the module numba takes a BLAS's functions
from when a kernel does call one. Imported only by the modules of compiled loops.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

from hrl_trpo.lazy import extension


def compiled(fn: Callable[..., Any] | None = None, /, **options: Any) -> Any:
    """``numba.njit(cache=True, **options)`` of ``fn``, or without the cache where numba finds
    no writable cache directory (the compilation is then paid once per process, not per
    machine). A decorator, bare or with ``options``."""
    if fn is None:
        return lambda f: compiled(f, **options)
    extension("scipy.linalg", "cython_blas")
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # numba's "cannot cache function ...: no locator available"
        return numba.njit(**options)(fn)
