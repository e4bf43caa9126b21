"""User mistakes in the Hydra apps end in one ``<prog>: error: ...`` line and exit status 2.

Kept free of torch and pandas so that both apps can import it before their heavy work.
``HYDRA_FULL_ERROR=1`` still gives the full traceback.
"""

from __future__ import annotations

import argparse
import atexit
import gc
import os
import re
import sys
from collections.abc import Callable, Mapping
from concurrent.futures.process import BrokenProcessPool
from typing import NoReturn

from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.shared import UserError

INTERRUPTED = (
    "interrupted: every finished iteration is kept; the same command with resume=true goes on "
    "from the last checkpoint"
)
TRACEBACK_ENV = "HRL_TRPO_TRACEBACK"  # "1" when the user asked for HYDRA_FULL_ERROR=1
SWEEP_DIR_ENV = "HRL_TRPO_SWEEP_DIR"  # the running sweep's directory, once it is claimed
RUN_DIR_ENV = "HRL_TRPO_RUN_DIR"  # the running single run's directory, once it is claimed


AMBIGUOUS = "Ambiguous value for argument"
"""How Hydra's error for a sweep's value in a single run (``seed=0,1`` without ``-m``) begins:
the command line's remedy is ``-m`` (the API's, its own ``sweep``)."""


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


def fail(prog: str, message: str, status: int = 2) -> NoReturn:
    print(f"{prog}: error: {message}", file=sys.stderr)
    sys.exit(status)


class OneLineParser(argparse.ArgumentParser):
    """argparse for the project's small tools: a usage mistake is one ``<prog>: error:`` line
    naming where the usage is, exit status 2, rather than the usage and then the error."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"{message} (`{self.prog} --help` gives the usage)")


def traceback_requested() -> bool:
    return os.environ.get(TRACEBACK_ENV) == "1"


def hydra_units(argv: list[str]) -> list[tuple[bool, list[str]]]:
    """``argv`` cut into Hydra's flags, each with the value it takes (``-cd DIR``, ``--cfg
    job``), and the other arguments one by one: ``(is_flag, tokens)`` in order."""
    from hrl_trpo.app.hydra_adapter import flag_actions

    actions = flag_actions()
    units: list[tuple[bool, list[str]]] = []
    i = 0
    while i < len(argv):
        token, action = argv[i], actions.get(argv[i])
        i += 1
        takes_value = action is not None and (
            action.nargs is None
            or (action.nargs == "?" and i < len(argv) and argv[i] in (action.choices or ()))
        )
        if takes_value and i < len(argv):
            units.append((True, [token, argv[i]]))
            i += 1
        else:
            units.append((action is not None, [token]))
    return units


def check_flags(prog: str, argv: list[str]) -> None:
    """Refuse an option Hydra does not have, or a flag's value outside its choices, in one line
    (argparse would print Hydra's whole usage under another program's name)."""
    from hrl_trpo.app.hydra_adapter import flag_actions

    actions, units = flag_actions(), hydra_units(argv)
    for k, (is_flag, tokens) in enumerate(units):
        head = tokens[0]
        if not is_flag:
            if not head.startswith("-"):
                continue  # an override
            head, _, given = head.partition("=")  # --flag=value, or an unknown option
            if not _is_known(head, actions):
                fail(prog, f"unknown option {tokens[0]!r} (`{prog} --help` lists the options)")
            if head not in actions:
                continue  # a long option's prefix: Hydra's parser reads it
            tokens = [head, given]
        value = tokens[1] if len(tokens) == 2 else None
        if value is None and k + 1 < len(units) and not units[k + 1][0]:
            word = units[k + 1][1][0]  # an optional value (--info X) no override can be
            value = word if "=" not in word and word[:1] not in "~+-" else None
        choices = actions[head].choices
        if value is not None and choices and value not in choices:
            fail(prog, f"{head} {value!r} is invalid: one of {', '.join(choices)}")


def _is_known(flag: str, names: Mapping[str, object]) -> bool:
    """One of Hydra's options (``names``), as its parser reads them: whole, a long option's
    unambiguous prefix (``--multi``), or a short option with its value attached (``-cdconf``)."""
    if flag.startswith("--"):
        return flag in names or len([n for n in names if n.startswith(flag)]) == 1
    return any(flag.startswith(n) for n in names if not n.startswith("--"))


def flags_first(argv: list[str]) -> list[str]:
    """``argv`` with Hydra's flags (``-m``, ``--cfg job``, ...) and their values moved before the
    overrides, so they work anywhere on the line: hydra-core 1.3's argparse takes the overrides
    as one positional list and rejects any override written after a flag."""
    units = hydra_units(argv)
    flags = [t for is_flag, ts in units if is_flag or ts[0].startswith("-") for t in ts]
    overrides = [ts[0] for is_flag, ts in units if not is_flag and not ts[0].startswith("-")]
    return flags + overrides


def exit_uncollected() -> None:
    """Freeze every object alive (:func:`gc.freeze`) as the process exits, in an exit handler
    registered once a process: the interpreter's shutdown collection would otherwise walk all
    that torch, pandas and the learners loaded, most of an app's exit. Its files are closed by
    then, and its logs' handlers by logging's own exit handler, which needs no collection."""
    atexit.unregister(gc.freeze)
    atexit.register(gc.freeze)


def run_app(
    app: Callable[[], object], prog: str, user_errors: tuple[type[BaseException], ...] = ()
) -> None:
    """Run a ``@hydra.main`` app; composition errors, :class:`hrl_trpo.shared.UserError` and
    ``user_errors`` become one line. The process exits past the shutdown collection
    (:func:`exit_uncollected`)."""
    exit_uncollected()
    full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    os.environ[TRACEBACK_ENV] = "1" if full_error else "0"
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let errors reach us instead of Hydra's report
    check_flags(prog, sys.argv[1:])
    sys.argv[1:] = flags_first(sys.argv[1:])
    stop_on_sigterm()
    modes = [
        f
        for f in ("-m", "--multirun", "-r", "--run", "-c", "--cfg", "-i", "--info")
        if f in sys.argv
    ]
    if len(modes) > 1:
        fail(prog, f"{' and '.join(modes)} cannot be combined: give one run mode or --cfg/--info")
    try:
        app()
    except BrokenProcessPool as ex:  # loky's TerminatedWorkerError: a sweep's worker died
        if full_error:
            raise
        fail(prog, worker_died(ex), 1)
    except (HydraException, OmegaConfBaseException, UserError, *user_errors) as ex:
        if full_error:
            raise
        text = one_line(ex)
        if text.startswith(AMBIGUOUS):  # Hydra's remedies follow on three more lines
            text += ": add -m to sweep over it, or write a list as key=[a,b], a string as key='a,b'"
        fail(prog, text)
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (hrl_trpo.app.errors.stop_on_sigterm)
        if full_error:
            raise
        fail(prog, interrupted(), 130)


def interrupted() -> str:
    """:data:`INTERRUPTED`, naming the directory to go on in once one is claimed: without it, a
    command that names none would start a new one, the default's name being the time."""
    for key, env in (("hydra.sweep.dir", SWEEP_DIR_ENV), ("hydra.run.dir", RUN_DIR_ENV)):
        if env in os.environ:
            return INTERRUPTED.replace("resume=true", f"{key}={os.environ[env]} resume=true")
    return INTERRUPTED


def worker_died(error: BaseException) -> str:
    """What a sweep whose worker process died (killed, or out of memory) says: the workers'
    exit codes (loky names them) and how to finish the sweep; every finished iteration is on
    disk, as after any kill."""
    codes = re.search(r"exit codes of the workers are (\{[^}]*\})", str(error))
    how = f"exit codes {codes.group(1)}" if codes else type(error).__name__
    return (
        f"a worker process died ({how}: killed, or out of memory); every finished iteration is "
        f"kept, and `hrl-trpo-status {_sweep_dir()}` prints the command that finishes the sweep"
    )


def _sweep_dir() -> str:
    """The running sweep's directory, as :class:`hrl_trpo.app.callbacks.RunGuard` pinned it."""
    return os.environ.get(SWEEP_DIR_ENV, "<sweep dir>")


TRACKER_WARNINGS = tuple(
    f"ignore:resource_tracker:UserWarning:{module}"
    for module in (
        "joblib.externals.loky.backend.resource_tracker",
        "multiprocessing.resource_tracker",
    )
)
"""``PYTHONWARNINGS`` entries: what loky's and multiprocessing's resource trackers warn as they
exit."""


def quiet_worker_cleanup() -> None:
    """Silence the resource trackers of the sweep's process pool, processes of their own that
    inherit this environment: after a worker is killed they remove the semaphores it left and
    warn of each as they exit, sometimes after the sweep's one line, which is then not the
    last."""
    entries = [e for e in os.environ.get("PYTHONWARNINGS", "").split(",") if e]
    entries += [e for e in TRACKER_WARNINGS if e not in entries]
    os.environ["PYTHONWARNINGS"] = ",".join(entries)


def stop_on_sigterm() -> None:
    """Make SIGTERM interrupt the main thread as Ctrl-C does, so a sweep stops its workers and
    ends in one line instead of dying with them still running."""
    import signal

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
