"""hrl_trpo.lazy: torch imported on its first use. A run whose policy steps in closed form (a
linear softmax) never imports it, alone, in a seed group, or checkpointed and resumed; a run that
needs it gets its thread count; a run's seeded generator draws what ``torch.Generator`` draws; a
package's compiled module loads without the package (extension)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hrl_trpo.lazy import SeededGenerator, as_array, generator_of, like, torch_loaded
from hrl_trpo.logs.mcaplog import read_run

# Each probe runs in a process of its own: this one imported torch with the test modules.
PROBE = """\
import json, sys
from hrl_trpo import train
import hrl_trpo.lazy as lazy

runs = json.loads(sys.argv[1])
seen = []
for out_dir, overrides in runs:
    train(*overrides, out_dir=out_dir, progress=False)
    seen.append([lazy.torch_loaded(), "torch" in sys.modules])
    if lazy.torch_loaded():
        seen[-1].append(sys.modules["torch"].get_num_threads())
print(json.dumps(seen))
"""

TINY = ["iterations=3", "algo.batch_steps=200"]


def _probe(runs: list[tuple[str, list[str]]]) -> list[list]:
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps(runs)], capture_output=True,
                          text=True, timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_closed_form_run_never_imports_torch_and_a_later_one_gets_its_threads(
    tmp_path: Path,
) -> None:
    """WGPPI on CartPole (a linear softmax, weighed in closed form) and the KNN baseline run,
    checkpointing every iteration, without torch; a run with an MLP baseline after them in the
    same process imports it (its network's first draw), with the thread count its config asks
    for."""
    runs = [
        (str(tmp_path / "wgppi"), ["algo=wgppi", "env=cartpole", *TINY, "checkpoint_interval_s=0"]),
        (str(tmp_path / "knn"), ["algo=knn", "env=cartpole", *TINY]),
        (str(tmp_path / "mlp"), ["algo=wgppi", "algo.baseline=mlp", *TINY, "torch_threads=1"]),
    ]
    seen = _probe(runs)
    assert seen[:2] == [[False, True], [False, True]]  # the lazy module only
    assert seen[2] == [True, True, 1]  # not torch's default, one thread per core
    for out_dir, _ in runs:
        assert len(read_run(Path(out_dir) / "metrics.mcap").iterations) == 3


@pytest.mark.slow
def test_a_closed_form_seed_group_never_imports_torch(tmp_path: Path) -> None:
    """A sweep's worker trains a group of linear-softmax runs without torch: here the group runs
    in the main process (``n_jobs=1``), which then reports whether torch was imported."""
    code = (
        "import sys; from hrl_trpo.app.cli import main; import hrl_trpo.lazy as lazy\n"
        "sys.argv = ['hrl_trpo', *sys.argv[1:]]\n"
        "try:\n    main()\nexcept SystemExit as e:\n    print('exit', e.code)\n"
        "print('torch', lazy.torch_loaded())\n"
    )
    args = ["-m", "algo=wgppi,vanilla", "env=cartpole", "seed=0,1", *TINY,
            "hydra.launcher.n_jobs=1", f"hydra.sweep.dir={tmp_path}"]  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "torch False" in proc.stdout, proc.stdout + proc.stderr[-2000:]
    assert len(list(tmp_path.glob("*/done.json"))) == 4


def test_a_seeded_generator_draws_what_torchs_generator_draws() -> None:
    """Made on its first draw, once: its stream is ``torch.Generator().manual_seed(seed)``'s."""
    lazy = SeededGenerator(1234)
    first = torch.randn(5, generator=generator_of(lazy), dtype=torch.float64)
    second = torch.rand(3, generator=generator_of(lazy), dtype=torch.float64)
    real = torch.Generator().manual_seed(1234)
    assert torch.equal(first, torch.randn(5, generator=real, dtype=torch.float64))
    assert torch.equal(second, torch.rand(3, generator=real, dtype=torch.float64))
    assert generator_of(real) is real


def test_a_step_hands_parameters_back_of_the_kind_given() -> None:
    """``like``: a tensor for a tensor (sharing the array's storage), an array for an array."""
    array = np.arange(3.0)
    tensor = like(torch.zeros(3, dtype=torch.float64), array)
    assert isinstance(tensor, torch.Tensor) and np.shares_memory(tensor.numpy(), array)
    back = like(array, tensor)
    assert isinstance(back, np.ndarray) and np.array_equal(back, array)
    assert as_array(torch.ones(2, requires_grad=True)).tolist() == [1.0, 1.0]
    assert torch_loaded()  # this process imported torch


EXTENSION_PROBE = """\
import importlib, sys
import numpy as np
from hrl_trpo.lazy import extension

blas = extension("scipy.linalg", "cython_blas")
print("package imported:", "scipy.linalg" in sys.modules)
print("the same module:", importlib.import_module("scipy.linalg.cython_blas") is blas)
import scipy.linalg
print("package works:", scipy.linalg.solve(np.eye(2), np.ones(2)).tolist())
print("again:", extension("scipy.linalg", "cython_blas") is blas)
try:
    extension("scipy.linalg", "no_such_module")
except ModuleNotFoundError as ex:
    print("missing:", ex)
"""


def test_an_extension_loads_without_its_package_and_is_the_module_later_imports_take() -> None:
    proc = subprocess.run([sys.executable, "-c", EXTENSION_PROBE], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.splitlines() == [
        "package imported: False",
        "the same module: True",
        "package works: [1.0, 1.0]",
        "again: True",
        "missing: No module named 'scipy.linalg.no_such_module'",
    ]
