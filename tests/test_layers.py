"""The layers point one way (docs/architecture.md): the maths (``hrl_trpo/core``) imports no env,
learner, config, Hydra or OmegaConf; the envs no learner, config, Hydra or OmegaConf; the
learners and the logs nothing of the app, the sweeps or the report; the shared types
(``hrl_trpo/shared.py``) and the imports of torch and numba (``lazy.py``, ``jit.py``) nothing
of the project above them; and no module imports itself through others."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "hrl_trpo"

FORBIDDEN = {
    "core": ("hrl_trpo.envs", "hrl_trpo.learners", "hrl_trpo.config", "hydra", "omegaconf"),
    "envs": (
        "hrl_trpo.learners",
        "hrl_trpo.config",
        "hrl_trpo.learners.loop",
        "hydra",
        "omegaconf",
    ),
    "learners": ("hrl_trpo.app", "hrl_trpo.sweeps", "hrl_trpo.report"),
    "logs": ("hrl_trpo.app", "hrl_trpo.sweeps", "hrl_trpo.report", "hrl_trpo.learners"),
}
"""What the modules of each layer may not import, at run time or for type checking alike."""


def imported(source: str, package: str) -> set[str]:
    """Every module an import statement anywhere in ``source`` names (a module of ``package``:
    relative imports are resolved against it), and each ``from`` import's ``module.name``."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p)
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


def forbidden(names: set[str], layer: str) -> list[str]:
    """The ``names`` that ``layer`` may not import."""
    bad = FORBIDDEN[layer]
    return sorted(n for n in names if any(n == b or n.startswith(f"{b}.") for b in bad))


def breaches(layer: str) -> list[str]:
    """``module: import`` for each forbidden import of the modules under ``hrl_trpo/<layer>``."""
    found = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        package = ".".join(path.relative_to(PACKAGE.parent).parts[:-1])
        for name in forbidden(imported(path.read_text(), package), layer):
            found.append(f"{path.relative_to(PACKAGE.parent)}: {name}")
    return found


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_a_layer_imports_nothing_above_it(layer: str) -> None:
    assert breaches(layer) == []


@pytest.mark.parametrize(("module", "allowed"), [("shared", ()), ("lazy", ()),
                                                 ("jit", ("hrl_trpo.lazy",))])  # fmt: skip
def test_the_bottom_layer_imports_nothing_of_the_project(module: str, allowed: tuple) -> None:
    """The shared types, and the imports of torch (lazy) and numba (jit) every layer uses."""
    names = imported((PACKAGE / f"{module}.py").read_text(), "hrl_trpo")
    ours = {n for n in names if n.split(".")[0] == "hrl_trpo"}
    assert not {n for n in ours if not any(n == a or n.startswith(f"{a}.") for a in allowed)}


def module_graph() -> dict[str, set[str]]:
    """Each module of the package and the modules of the package it imports (anywhere in it)."""
    sources = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        sources[name] = (
            path.read_text(),
            name if parts[-1] == "__init__" else name.rsplit(".", 1)[0],
        )
    return {
        name: {n for n in imported(text, package) if n in sources and n != name}
        for name, (text, package) in sources.items()
    }


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of ``graph`` with more than one module (Tarjan's)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = stack[stack.index(v) :]
            del stack[stack.index(v) :]
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_itself_through_others() -> None:
    graph = module_graph()
    assert len(graph) > 40 and cycles(graph) == []


def test_the_cycle_check_finds_a_cycle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]


def test_the_check_finds_an_import_however_it_is_written() -> None:
    """Relative, inside a function, or for type checking only: each is found."""
    source = (
        "from typing import TYPE_CHECKING\n"
        "import numpy as np\n"
        "if TYPE_CHECKING:\n    from ..envs.sampler import Episodes\n"
        "def f():\n    import omegaconf.errors\n    from hydra import main\n"
        "from . import policies\n"
    )
    names = imported(source, "hrl_trpo.core")
    assert forbidden(names, "core") == [
        "hrl_trpo.envs.sampler",
        "hrl_trpo.envs.sampler.Episodes",
        "hydra",
        "hydra.main",
        "omegaconf.errors",
    ]
    assert "hrl_trpo.core.policies" in names and not forbidden({"numpy"}, "core")


def test_importing_the_maths_and_the_envs_imports_no_hydra() -> None:
    """In a fresh interpreter, every module under ``hrl_trpo.core`` and then ``hrl_trpo.envs``
    imported: no Hydra, OmegaConf, config or learner among the modules loaded, and no env
    loaded by the maths."""
    script = """
import importlib, pkgutil, sys
import hrl_trpo.core, hrl_trpo.envs
def load(package):
    names = [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]
    for name in names:
        importlib.import_module(name)
    return len(names)
n = load(hrl_trpo.core)
envs = sorted(m for m in sys.modules if m.startswith("hrl_trpo.envs."))
n += load(hrl_trpo.envs)
from hrl_trpo.shared import UserError
assert type(UserError("x")) is UserError  # the plain error, with or without the app
bad = ("hydra", "omegaconf", "hrl_trpo.config", "hrl_trpo.learners")
print(n, envs, sorted({b for b in bad for m in sys.modules if m == b or m.startswith(b + ".")}))
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    count, rest = run.stdout.strip().split(" ", 1)
    assert int(count) >= 15 and rest == "[] []", run.stdout
