"""``python -m hrl_trpo.report sweep_dirs=[...] name=NAME``: the report stage as a Hydra app.

User mistakes (a missing sweep dir, a bad option) end in one ``hrl_trpo.report: error: ...``
line and exit status 2; set ``HYDRA_FULL_ERROR=1`` for the full traceback.
"""

from __future__ import annotations

import logging
import shlex
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.config import CONF_DIR
from hrl_trpo.errors import fail, one_line, run_app
from hrl_trpo.report.config import ReportError, checked

PROG = "hrl_trpo.report"
log = logging.getLogger("hrl_trpo.report")


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="report")
def app(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    command = shlex.join(["python", "-m", "hrl_trpo.report", *hc.overrides.task])
    try:
        options = checked(OmegaConf.to_object(cfg))
        # imported once the options are known good: pandas, scipy and matplotlib take seconds
        from hrl_trpo.report.build import make_report

        report = make_report(options, Path(cfg.out_dir), command)
    except (ReportError, OmegaConfBaseException) as ex:
        fail(PROG, one_line(ex))  # exit here: past this point Hydra adds an "Error executing" line
    runs = report.sweep.runs
    log.info(
        "%d runs (%d used), %d figures -> %s",
        len(runs),
        int(runs["included"].sum()),
        len(report.results),
        report.markdown,
    )
    for result in report.results:
        for claim in result.claims:
            log.info("%s: %s: %s", result.spec.key, claim.text, claim.overall)


def main() -> None:
    run_app(app, PROG)


if __name__ == "__main__":
    main()
