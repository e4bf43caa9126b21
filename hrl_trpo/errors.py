"""User mistakes in the Hydra apps end in one ``<prog>: error: ...`` line and exit status 2.

Kept free of torch and pandas so that both apps can import it before their heavy work.
``HYDRA_FULL_ERROR=1`` still gives the full traceback.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import NoReturn

from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from omegaconf.errors import OmegaConfBaseException

TRACEBACK_ENV = "HRL_TRPO_TRACEBACK"  # "1" when the user asked for HYDRA_FULL_ERROR=1


def one_line(ex: BaseException) -> str:
    """The first line of a Hydra/OmegaConf error, with its cause and the valid options."""
    text = str(ex).strip().splitlines()[0] if str(ex).strip() else type(ex).__name__
    if isinstance(ex, OverrideParseException):
        text = f"cannot parse override {ex.override!r}: {text}"
    if isinstance(ex, MissingConfigException) and ex.options:
        options = sorted(o for o in ex.options if not o.endswith("_schema"))
        text += f" (available: {', '.join(options)})"
    cause = ex.__cause__
    if isinstance(cause, OmegaConfBaseException) and str(cause).strip():
        text = f"{text.rstrip('.')}: {str(cause).strip().splitlines()[0]}"
    return text


def fail(prog: str, message: str) -> NoReturn:
    print(f"{prog}: error: {message}", file=sys.stderr)
    sys.exit(2)


def traceback_requested() -> bool:
    return os.environ.get(TRACEBACK_ENV) == "1"


def run_app(
    app: Callable[[], object], prog: str, user_errors: tuple[type[BaseException], ...] = ()
) -> None:
    """Run a ``@hydra.main`` app; composition errors and ``user_errors`` become one line."""
    full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    os.environ[TRACEBACK_ENV] = "1" if full_error else "0"
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let errors reach us instead of Hydra's report
    try:
        app()
    except (HydraException, OmegaConfBaseException, *user_errors) as ex:
        if full_error:
            raise
        fail(prog, one_line(ex))
