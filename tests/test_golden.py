"""Golden records: every experiment preset at tiny scale logs exactly what it logged before.

A refactor changes no number. Each preset's sweep (its ``hydra.sweeper.params``, seeds 0 and 1,
3 iterations, batches capped at 500 steps) is run in-process, and every ``/iteration``,
``/episode``, ``/update`` and ``/event`` message (timings dropped) must equal the file recorded in
``tests/golden/`` before the change. Re-record only for a change that is meant to move numbers:
``python tests/test_golden.py``, and say why in the commit.

The flat linear-softmax presets compute in numpy and log the same bits on every machine seen
(an Intel Xeon and an AMD EPYC). The others (``PLATFORM_BOUND``) go through torch's float
kernels, whose last bits depend on the processor (MKL and oneDNN take other code paths on
other CPUs) and on the pinned numerics packages: their records are kept per platform
(``tests/golden/<platform>/``), and on a platform with none recorded the test is skipped, saying
how to record them before a change.
"""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir
from mcap.reader import make_reader

from hrl_trpo.cli import CONF_DIR
from hrl_trpo.run import METRICS_FILE, run

GOLDEN_DIR = Path(__file__).parent / "golden"
PLATFORM_BOUND = {"fig2_3", "fig4_2", "puddle"}  # Swimmer's MLP, the hierarchical learners
PRESETS = sorted(  # not the searches (tune_*): their trials are what Optuna's sampler draws
    p.stem for p in (CONF_DIR / "experiment").glob("*.yaml") if not p.stem.startswith("tune_")
)
TIMINGS = {"wall_time", "sample_seconds", "update_seconds"}
SEEDS = "0,1"
ITERATIONS = 3
MAX_BATCH = 500
BATCH_KEYS = ("batch_steps", "record_steps")  # Alg. 4's record_steps was its batch_steps


def sweep_jobs(preset: str) -> list[list[str]]:
    """The overrides of each job of ``preset``'s sweep, seeds 0 and 1, in Hydra's order."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment={preset}"], return_hydra_config=True)
    params = dict(cfg.hydra.sweeper.params)
    params["seed"] = SEEDS
    keys = list(params)
    values = [str(params[k]).split(",") for k in keys]
    return [
        [f"{k}={v}" for k, v in zip(keys, combo, strict=True)]
        for combo in itertools.product(*values)
    ]


def job_records(preset: str, job: list[str], out_dir: Path) -> dict[str, list[dict[str, Any]]]:
    """Run one job at tiny scale; its messages by topic, in the order they were written."""
    overrides = [f"experiment={preset}", *job, f"iterations={ITERATIONS}"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
        caps = [f"algo.{k}={MAX_BATCH}" for k in BATCH_KEYS if cfg.algo.get(k, 0) > MAX_BATCH]
        cfg = compose("config", overrides=[*overrides, *caps])
    run(cfg, out_dir, progress=False)
    topics: dict[str, list[dict[str, Any]]] = {}
    with open(out_dir / METRICS_FILE, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            record = {k: v for k, v in json.loads(message.data).items() if k not in TIMINGS}
            topics.setdefault(channel.topic, []).append(record)
    return topics


def preset_records(preset: str, tmp: Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    return {
        ",".join(job): job_records(preset, job, tmp / str(i))
        for i, job in enumerate(sweep_jobs(preset))
    }


def platform_name() -> str:
    """What the last bits of torch's float kernels depend on: the machine, the CPU's vendor and
    the instruction set torch dispatches to, and the numerics packages' versions."""
    import platform

    import mujoco
    import numpy
    import torch

    vendor = "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("vendor_id"):
                vendor = line.split(":", 1)[1].strip()
                break
    return (
        f"{platform.machine()}-{vendor}-{torch.backends.cpu.get_cpu_capability()}"
        f"-torch{torch.__version__}-numpy{numpy.__version__}-mujoco{mujoco.__version__}"
    )


def golden_file(preset: str) -> Path:
    if preset in PLATFORM_BOUND:
        return GOLDEN_DIR / platform_name() / f"{preset}.json"
    return GOLDEN_DIR / f"{preset}.json"


def canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


@pytest.mark.slow
@pytest.mark.parametrize("preset", PRESETS)
def test_preset_logs_the_golden_records(preset: str, tmp_path: Path) -> None:
    path = golden_file(preset)
    if not path.exists():
        pytest.skip(
            f"no golden records of {preset} for this platform ({path.parent.name}): record "
            "them with `python tests/test_golden.py` before changing code"
        )
    golden = json.loads(path.read_text())
    now = preset_records(preset, tmp_path)
    assert list(now) == list(golden), "the preset's sweep has other jobs than when recorded"
    for job, topics in golden.items():
        assert sorted(now[job]) == sorted(topics), f"{job}: other topics"
        for topic, records in topics.items():
            for i, (new, old) in enumerate(zip(now[job][topic], records, strict=True)):
                assert canonical(new) == canonical(old), f"{job} {topic} record {i}"


def record() -> None:
    """Write every preset's golden records (or those named on the command line) from the code
    as it is now: ``tests/golden/<preset>.json``, or the platform's folder for a
    ``PLATFORM_BOUND`` one."""
    import tempfile

    for preset in sys.argv[1:] or PRESETS:
        with tempfile.TemporaryDirectory() as tmp:
            records = preset_records(preset, Path(tmp))
        path = golden_file(preset)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(records, indent=None) + "\n")
        print(f"{path}: {len(records)} jobs", file=sys.stderr)


if __name__ == "__main__":
    record()
