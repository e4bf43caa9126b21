"""hrl_trpo.jit: numba's njit with its on-disk cache, and numba's BLAS loaded alone. A process
that runs the compiled loops never imports ``scipy.linalg``, whose import numba's first dispatch
would otherwise make, and a kernel that calls a BLAS still gets one."""

from __future__ import annotations

import subprocess
import sys

import numba
import numpy as np
import pytest

from hrl_trpo.jit import compiled

# In a process of its own: this one may have imported scipy.linalg with other test modules.
PROBE = """\
import sys
import numpy as np
from hrl_trpo.config import EnvConfig
from hrl_trpo.envs.vector import CartPoleVector, make_vector_env
from hrl_trpo.jit import compiled

env = make_vector_env(EnvConfig(id="CartPole-v1"), [1, 2, 3, 4])
assert isinstance(env, CartPoleVector)
for i in range(4):
    env.reset(i)
for _ in range(5):
    env.step(np.arange(4), np.zeros(4, dtype=np.int64))
print("linalg after a compiled env's steps:", "scipy.linalg" in sys.modules)


@compiled
def dot(a, b):
    return np.dot(a, b)  # numba calls the BLAS of scipy.linalg.cython_blas


print("dot:", dot(np.arange(3.0), np.arange(3.0)))
print("linalg after a BLAS call:", "scipy.linalg" in sys.modules)
"""


def test_compiled_envs_step_without_scipy_linalg_and_a_kernel_still_finds_a_blas() -> None:
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert "linalg after a compiled env's steps: False" in lines
    assert "dot: 5.0" in lines
    assert "linalg after a BLAS call: False" in lines  # numba took the module loaded alone


def test_compiled_without_a_cache_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where numba finds no writable cache directory (it raises at decoration), a function is
    compiled without its cache instead of failing the import, with the options asked for."""
    real_njit = numba.njit
    asked: list[dict] = []

    def njit(*args: object, cache: bool = False, **kwargs: object) -> object:
        asked.append({"cache": cache, **kwargs})
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x'")
        return real_njit(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", njit)

    def double(x: float) -> float:
        return 2.0 * x

    bare = compiled(double)
    assert asked == [{"cache": True}, {"cache": False}]  # before its first call compiles it
    assert bare(3.0) == 6.0
    assert isinstance(bare, numba.core.registry.CPUDispatcher)
    asked.clear()
    with_options = compiled(error_model="numpy")(lambda x: x / 0.0)
    assert asked == [{"cache": c, "error_model": "numpy"} for c in (True, False)]
    assert with_options(1.0) == np.inf  # numpy's float errors: no ZeroDivisionError
