"""A wheel built from the repository carries its configs and its console scripts: installed (not
editable) and run from another directory, ``python -m hrl_trpo iterations=1`` works and
``hrl-trpo``, ``hrl-trpo-report``, ``hrl-trpo-status`` and ``hrl-trpo-export`` answer
``--help``."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # builds a wheel: `pytest -m "not slow"` skips it

SCRIPTS = {
    "hrl-trpo": "python -m hrl_trpo [group=option ...]",
    "hrl-trpo-report": "usage: hrl-trpo-report DIR... [key=value ...]",
    "hrl-trpo-status": "usage: hrl-trpo-status [-h] directory",
    "hrl-trpo-export": "usage: hrl-trpo-export [-h]",
}
"""Each console script and a line of its ``--help``."""


def check_scripts(bin_dir: Path, cwd: Path, env: dict[str, str]) -> None:
    """Every script of :data:`SCRIPTS` is in ``bin_dir`` and prints its help, writing nothing."""
    for script, line in SCRIPTS.items():
        path = bin_dir / script
        assert path.is_file(), path
        proc = subprocess.run(
            [str(path), "--help"], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr
        assert line in proc.stdout, (script, proc.stdout)
    assert list(cwd.iterdir()) == []


def test_every_package_of_the_repository_is_in_the_wheel() -> None:
    """Each folder with an ``__init__.py`` under hrl_trpo/ and hydra_plugins/ is one of
    pyproject's ``packages`` (setuptools ships only those)."""
    with open(ROOT / "pyproject.toml", "rb") as f:
        listed = set(tomllib.load(f)["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("hrl_trpo", "hydra_plugins")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found and found <= listed, sorted(found - listed)


def pip(*args: str, cwd: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "pip", *args, "--quiet", "--disable-pip-version-check"],
        cwd=cwd, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr


def test_a_built_wheel_runs_from_another_directory(tmp_path: Path) -> None:
    pip("wheel", "--no-deps", "-w", str(tmp_path / "dist"), str(ROOT),
        cwd=tmp_path)  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("hrl_trpo-*.whl")
    target = tmp_path / "site"
    pip("install", "--no-deps", "--target", str(target), str(wheel), cwd=tmp_path)
    assert (target / "hrl_trpo" / "conf" / "experiment" / "fig3_1.yaml").is_file()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}  # the installed copy before the checkout
    env.pop("HYDRA_FULL_ERROR", None)
    check_scripts(target / "bin", elsewhere, env)
    where = subprocess.run(
        [sys.executable, "-c", "import hrl_trpo.config as c; print(c.__file__, c.CONF_DIR)"],
        cwd=elsewhere, env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert where.stdout.split() == [
        str(target / "hrl_trpo" / "config.py"),
        str(target / "hrl_trpo" / "conf"),
    ]
    proc = subprocess.run(
        [sys.executable, "-m", "hrl_trpo", "iterations=1", "algo.batch_steps=200"],
        cwd=elsewhere, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert len(list(elsewhere.glob("runs/*/*/metrics.mcap"))) == 1


def test_the_editable_install_has_the_console_scripts(tmp_path: Path) -> None:
    """``pip install -e .`` (make setup) puts the three scripts beside this interpreter."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    check_scripts(Path(sys.executable).parent, tmp_path, env)
