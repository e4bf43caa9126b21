"""``hrl-trpo-report DIR... [key=value ...]`` (or ``python -m hrl_trpo.report``): the report
stage as a Hydra app. ``DIR...`` is short for ``sweep_dirs=[DIR,...]``; ``--help`` lists the keys.

User mistakes (a missing sweep dir, a bad option) end in one ``hrl_trpo.report: error: ...``
line and exit status 2; set ``HYDRA_FULL_ERROR=1`` for the full traceback.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import re
import shlex
import sys
import textwrap
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.app.errors import fail, hydra_units, one_line, run_app
from hrl_trpo.config import CONF_DIR, typed
from hrl_trpo.report.config import KEY_HELP, ReportConfig, ReportError, check_out_dir, checked

PROG = "hrl_trpo.report"
log = logging.getLogger("hrl_trpo.report")

PLAIN = re.compile(r"[\w./-]+")
"""A path Hydra's override grammar takes unquoted."""

EXAMPLES = """\
Examples:
  hrl-trpo-report runs/multirun/2017-06-01/10-00-00_ab12cd       one sweep: reports/report/
  hrl-trpo-report runs/reproduce/quick/fig3_2 name=quick/fig3_2  into reports/quick/fig3_2/
  hrl-trpo-report runs/a runs/b figure=fig3_1 band=ci smooth=5   two sweeps as one figure
  python -m hrl_trpo.report sweep_dirs=[runs/a,runs/b]           the sweeps as an override
"""


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="report")
def app(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    command = shlex.join(["python", "-m", "hrl_trpo.report", *hc.overrides.task])
    try:
        options = checked(OmegaConf.to_object(cfg))
        named = any(o.split("=", 1)[0].lstrip("+~") == "out_dir" for o in hc.overrides.task)
        check_out_dir(str(cfg.out_dir), None if named else str(cfg.name))
        # imported once the options are known good: pandas, scipy and matplotlib take seconds
        from hrl_trpo.report.build import make_report

        report = make_report(options, Path(cfg.out_dir), command)
    except (ReportError, OmegaConfBaseException) as ex:
        fail(PROG, one_line(ex))  # exit here: past this point Hydra adds an "Error executing" line
    from hrl_trpo.report.markdown import shown_path
    from hrl_trpo.shared import plural

    runs = report.sweep.runs
    log.info(
        "%s (%d used), %s -> %s",
        plural(len(runs), "run"),
        int(runs["included"].sum()),
        plural(len(report.results), "figure"),
        shown_path(report.markdown),
    )
    for result in report.results:
        for claim in result.claims:
            log.info("%s: %s: %s", result.spec.key, claim.text, claim.overall)


def _default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def usage() -> str:
    """What ``--help`` prints: what the report does, its usage, every key of
    :class:`ReportConfig` with its default, and examples."""
    keys = []
    for f in dataclasses.fields(ReportConfig):
        keys.append(f"  {f.name}={typed(_default(f))}")
        keys += textwrap.wrap(
            KEY_HELP[f.name], 88, initial_indent=" " * 6, subsequent_indent=" " * 6
        )
    return "\n".join(
        [
            "usage: hrl-trpo-report DIR... [key=value ...]",
            "       python -m hrl_trpo.report DIR... [key=value ...]",
            "       python -m hrl_trpo.report sweep_dirs=[DIR,...] [key=value ...]",
            "",
            "The report of one or more sweeps: each thesis figure's learning curves (return vs",
            "iteration and vs env steps, PNG and PDF), its tables (final return, AUC, iterations",
            "to threshold), the paired tests of its thesis claim, the experiments' commands and",
            "configs, and every run left out and why. Writes out_dir/report.md (and claims.md,",
            "claims.json when a figure has a claim); reads the runs only. A DIR is a sweep's",
            "directory, a parent of sweeps, or one run's; several are reported together.",
            "",
            "Keys (key=value; conf/report.yaml, schema hrl_trpo/report/config.py):",
            *keys,
            "",
            EXAMPLES.rstrip(),
            "",
            "HYDRA_FULL_ERROR=1 shows the traceback of an error; --hydra-help lists Hydra's flags;",
            "docs/configuration.md describes every key.",
        ]
    )


def _quoted(path: str) -> str:
    """``path`` as an element of a Hydra list override, quoted if the grammar needs it (a job
    directory's name holds ``=`` and ``,``)."""
    if PLAIN.fullmatch(path):
        return path
    return "'" + path.replace("\\", "\\\\").replace("'", "\\'") + "'"


def with_sweep_dirs(argv: list[str]) -> list[str]:
    """``argv`` with its positional directories as one ``sweep_dirs=[...]`` override: an
    argument is a directory if it is one, or if it holds no ``=`` and is no flag (a mistyped
    directory is then named as missing). Hydra's flags and their values are left as they are."""
    out: list[str] = []
    dirs: list[str] = []
    for is_flag, tokens in hydra_units(argv):
        token = tokens[0]
        if is_flag or token.startswith("-") or ("=" in token and not Path(token).is_dir()):
            out.extend(tokens)
        else:
            dirs.append(token)
    if not dirs:
        return out
    if any(t.split("=", 1)[0].lstrip("+~") == "sweep_dirs" for t in out):
        fail(PROG, f"{shlex.join(dirs)} and sweep_dirs=... both name sweeps: give one of them")
    return [*out, f"sweep_dirs=[{','.join(_quoted(d) for d in dirs)}]"]


def check_keys(argv: list[str]) -> None:
    """Refuse, in one line naming the nearest keys, an override of a key the report lacks, and
    tell a new entry of a mapping key (``thresholds.MyEnv-v0=400``) that it takes a ``+``."""
    fields = {f.name: _default(f) for f in dataclasses.fields(ReportConfig)}
    for is_flag, tokens in hydra_units(argv):
        token = tokens[0]
        skip = is_flag or "=" not in token or token.startswith(("+", "~", "-", "hydra."))
        if skip or Path(token).is_dir():  # a job directory's name holds "="
            continue
        key = token.split("=", 1)[0]
        head, _, entry = key.partition(".")
        if head not in fields:
            close = difflib.get_close_matches(head, list(fields), n=3, cutoff=0.6)
            hint = f"did you mean {' or '.join(close)}? " if close else ""
            fail(PROG, f"{key!r} is not a key of the report: {hint}(hrl-trpo-report --help)")
        default = fields[head]
        if entry and isinstance(default, dict) and entry.split(".")[0] not in default:
            fail(PROG, f"{head} has no entry {entry!r}: add one with +{token}")


def main() -> None:
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(usage())
        return
    check_keys(sys.argv[1:])
    sys.argv[1:] = with_sweep_dirs(sys.argv[1:])
    run_app(app, PROG)


if __name__ == "__main__":
    main()
