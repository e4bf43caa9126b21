"""What produced a run: package versions and the git commit of this checkout."""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGES = (
    "hrl_trpo",
    "torch",
    "gymnasium",
    "mujoco",
    "numpy",
    "scipy",
    "hydra-core",
    "omegaconf",
    "mcap",
    "pandas",
    "seaborn",
)


@functools.cache
def package_versions() -> dict[str, str]:
    """The versions of :data:`PACKAGES` (once per process: a seed group's runs share them)."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


@functools.cache
def git_commit() -> str:
    """``HEAD`` of the source checkout, with ``-dirty`` if it has uncommitted changes (looked up
    once per process, when its first run starts: the code it runs was imported by then)."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")
