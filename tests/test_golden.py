"""Golden records: every experiment preset at tiny scale logs exactly what it logged before.

A refactor changes no number. Each preset's sweep (its ``hydra.sweeper.params``, seeds 0 and 1,
3 iterations, batches capped at 500 steps) is run, and every ``/iteration``, ``/episode``,
``/update`` and ``/event`` message (timings dropped) is compared with the file recorded in
``tests/golden/<platform>/`` before the change.

The last bits of a float depend on the instructions its kernels dispatch to: numpy's SIMD
loops, torch's ATen kernels and MKL each pick a code path for the processor. A *dispatch level*
pins all three with environment variables read at import (``LEVELS``), so one machine runs, and
records, every level at or below its own: an AVX-512 machine its ``X86_V4``, ``X86_V3`` and
``X86_V2``; an AVX2 one the last two. Each level runs in a child process with its variables set.

- Records of the same platform (machine, CPU vendor, level, numerics packages): identical bits.
- No records of that platform: the nearest recorded platform's, with integers, strings and
  booleans (counts, lengths, actions, accept/reject decisions) exact and floats within
  ``RTOL`` (relative) / ``ATOL`` (absolute): a one-ulp change passes, a moved number fails.
  Swimmer's chaotic dynamics get a looser tolerance over a shorter horizon (``LOOSE``).

Re-record only for a change that is meant to move numbers: ``python tests/test_golden.py
--record [PRESET ...]`` (every level this machine can run), and say why in the commit.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
GOLDEN_DIR = Path(__file__).parent / "golden"
CONF_DIR = ROOT / "conf"
PRESETS = sorted(  # not the searches (tune_*): their trials are what Optuna's sampler draws
    p.stem for p in (CONF_DIR / "experiment").glob("*.yaml") if not p.stem.startswith("tune_")
)
TIMINGS = {"wall_time", "sample_seconds", "update_seconds"}
SEEDS = "0,1"
ITERATIONS = 3
MAX_BATCH = 500
BATCH_KEYS = ("batch_steps", "record_steps")  # Alg. 4's record_steps was its batch_steps

# Another processor's records: no count, action or decision differs between the levels recorded
# at this scale, and floats only in their last digits, amplified most by the conjugate gradients
# of Acrobot and the puddle world; RTOL sits well above that and well below what a real change
# moves (a discount of 0.98 for 0.99: the tolerance test below).
RTOL = 1e-3
ATOL = 1e-12
# Swimmer's float32 MLP under torch's DEFAULT kernels moves its first step's KL (a difference of
# float32 log-probabilities) by more than RTOL, and MuJoCo's dynamics amplify that into other
# returns within a few batches: on another platform its records are compared within a looser
# rtol for the first iteration, then in structure only (topics, record counts, keys).
# Preset -> (the first iteration compared in structure only, rtol).
LOOSE = {"fig2_3": (1, 1e-2)}

_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
# x86-64 dispatch levels, highest first: the variables that lower numpy, ATen and MKL to each.
LEVELS: dict[str, dict[str, str]] = {
    "X86_V4": {
        "NPY_DISABLE_CPU_FEATURES": "",
        "ATEN_CPU_CAPABILITY": "avx512",
        "MKL_ENABLE_INSTRUCTIONS": "AVX512",
    },
    "X86_V3": {
        "NPY_DISABLE_CPU_FEATURES": _AVX512,
        "ATEN_CPU_CAPABILITY": "avx2",
        "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    },
    "X86_V2": {
        "NPY_DISABLE_CPU_FEATURES": f"X86_V3 {_AVX512}",
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
    },
}
TORCH_CAPABILITY = {"X86_V4": "AVX512", "X86_V3": "AVX2", "X86_V2": "DEFAULT"}
NATIVE = "native"  # a machine with no levels of its own (not x86-64): its variables as they are


_NUMPY_LEVEL = (
    "from numpy._core._multiarray_umath import __cpu_features__ as f;"
    f"print(next((v for v in {list(LEVELS)!r} if f.get(v)), {NATIVE!r}))"
)


def numpy_level() -> str:
    """The highest x86-64 level numpy's SIMD loops dispatch to in this process."""
    from numpy._core._multiarray_umath import __cpu_features__ as features

    return next((level for level in LEVELS if features.get(level)), NATIVE)


def machine_levels() -> list[str]:
    """The dispatch levels this machine can run, highest first: its own and every lower one."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return [NATIVE]
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": ""}
    top = subprocess.run(
        [sys.executable, "-c", _NUMPY_LEVEL], env=env, capture_output=True, text=True, check=True
    ).stdout.strip()
    names = list(LEVELS)
    return names[names.index(top) :] if top in LEVELS else [NATIVE]


def platform_name() -> str:
    """What a run's last bits depend on: the machine, the CPU's vendor, the level numpy and
    torch dispatch to, and the numerics packages' versions."""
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
        f"{platform.machine()}-{vendor}-{numpy_level()}-{torch.backends.cpu.get_cpu_capability()}"
        f"-torch{torch.__version__}-numpy{numpy.__version__}-mujoco{mujoco.__version__}"
    )


def sweep_jobs(preset: str) -> list[list[str]]:
    """The overrides of each job of ``preset``'s sweep, seeds 0 and 1, in Hydra's order."""
    from hydra import compose, initialize_config_dir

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


def tiny_config(preset: str, job: list[str], extra: list[str]) -> Any:
    """``preset``'s job ``job`` composed at the records' scale: ``ITERATIONS`` iterations and
    batches capped at ``MAX_BATCH`` steps, the caps applied as Hydra applies an override."""
    from hydra import compose, initialize_config_dir

    from hrl_trpo.app.hydra_adapter import apply_overrides

    overrides = [f"experiment={preset}", *job, f"iterations={ITERATIONS}", *extra]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    apply_overrides(cfg, [f"algo.{k}={MAX_BATCH}" for k in BATCH_KEYS
                          if cfg.algo.get(k, 0) > MAX_BATCH])  # fmt: skip
    return cfg


def job_records(
    preset: str,
    job: list[str],
    out_dir: Path,
    extra: list[str],
    families: dict[tuple[str, ...], Any] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Run one job at tiny scale; its messages by topic, in the order they were written. With
    ``families``, a job whose family (its overrides but ``seed``) is there is that config with
    its seed applied, and a new family's config is kept there."""
    import copy

    from mcap.reader import make_reader

    from hrl_trpo.app.hydra_adapter import apply_overrides
    from hrl_trpo.app.run import METRICS_FILE, run

    seeds = [o for o in job if o.split("=", 1)[0] == "seed"]
    family = tuple(o for o in job if o not in seeds)
    if families is not None and family in families and len(seeds) == 1:
        cfg = copy.deepcopy(families[family])
        apply_overrides(cfg, seeds)
    else:
        cfg = tiny_config(preset, job, extra)
        if families is not None:
            families[family] = copy.deepcopy(cfg)
    run(cfg, out_dir, progress=False)
    topics: dict[str, list[dict[str, Any]]] = {}
    with open(out_dir / METRICS_FILE, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            record = {k: v for k, v in json.loads(message.data).items() if k not in TIMINGS}
            topics.setdefault(channel.topic, []).append(record)
    return topics


def preset_records(
    preset: str, tmp: Path, extra: list[str] = ()
) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Every job of ``preset``'s tiny sweep: ``job -> topic -> records``. The jobs of a family
    that differ only in ``seed`` are composed once, each other seed applied to the family's
    config as the seed-group launcher applies it (``SweepComposer``)."""
    families: dict[tuple[str, ...], Any] = {}
    return {
        ",".join(job): job_records(preset, job, tmp / str(i), list(extra), families)
        for i, job in enumerate(sweep_jobs(preset))
    }


def records_at(
    level: str, preset: str, tmp: Path, extra: list[str] = ()
) -> tuple[str, dict[str, Any]]:
    """``preset``'s records run at ``level`` in a child process: ``(platform, records)``."""
    out = tmp / f"{preset}-{level}.json"
    env = {**os.environ, **LEVELS.get(level, {})}
    command = [sys.executable, __file__, "--child", level, "--out", str(out), preset, *extra]
    subprocess.run(command, env=env, cwd=ROOT, check=True)
    found = json.loads(out.read_text())
    return found["platform"], found["records"]


def golden_file(name: str, preset: str) -> Path:
    return GOLDEN_DIR / name / f"{preset}.json"


def _fields(name: str) -> dict[str, str]:
    machine_, vendor, np_level, torch_level, rest = name.split("-", 4)
    return {"machine": machine_, "vendor": vendor, "numpy": np_level, "aten": torch_level,
            "packages": rest}  # fmt: skip


def nearest_platform(name: str, preset: str) -> str | None:
    """The recorded platform of ``preset`` closest to ``name``: the same machine first, then
    the same packages, the same numpy and ATen levels, the same vendor."""
    recorded = [d.name for d in GOLDEN_DIR.iterdir() if golden_file(d.name, preset).exists()]
    if not recorded:
        return None
    want = _fields(name)
    order = ("machine", "packages", "numpy", "aten", "vendor")

    def score(other: str) -> tuple[bool, ...]:
        have = _fields(other)
        return tuple(have[k] == want[k] for k in order)

    return max(sorted(recorded), key=score)


def canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def assert_identical(now: dict[str, Any], golden: dict[str, Any]) -> None:
    """The same jobs, topics and records, bit for bit."""
    assert list(now) == list(golden), "the preset's sweep has other jobs than when recorded"
    for job, topics in golden.items():
        assert sorted(now[job]) == sorted(topics), f"{job}: other topics"
        for topic, records in topics.items():
            for i, (new, old) in enumerate(zip(now[job][topic], records, strict=True)):
                assert canonical(new) == canonical(old), f"{job} {topic} record {i}"


def _close(a: Any, b: Any, rtol: float) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        both_nan = math.isnan(a) and math.isnan(b)
        return both_nan or math.isclose(a, b, rel_tol=rtol, abs_tol=ATOL)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, rtol) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return sorted(a) == sorted(b) and all(_close(a[k], b[k], rtol) for k in a)
    return type(a) is type(b) and a == b  # counts, actions, decisions, names: exact


def assert_close(
    now: dict[str, Any], golden: dict[str, Any], horizon: float = math.inf, rtol: float = RTOL
) -> None:
    """The same jobs, topics, record counts and discrete values; floats within ``rtol``.
    Records of iterations from ``horizon`` on are compared in their keys only."""
    assert list(now) == list(golden), "the preset's sweep has other jobs than when recorded"
    for job, topics in golden.items():
        assert sorted(now[job]) == sorted(topics), f"{job}: other topics"
        for topic, records in topics.items():
            assert len(now[job][topic]) == len(records), f"{job} {topic}: other record count"
            for i, (new, old) in enumerate(zip(now[job][topic], records, strict=True)):
                assert sorted(new) == sorted(old), f"{job} {topic} record {i}: other keys"
                if old.get("iteration", 0) >= horizon:
                    continue
                bad = [k for k in sorted(old) if not _close(new[k], old[k], rtol)]
                assert not bad, f"{job} {topic} record {i}: {bad[0]} {new[bad[0]]!r} " + (
                    f"against {old[bad[0]]!r} (rtol {rtol}, atol {ATOL})"
                )


def check(name: str, preset: str, records: dict[str, Any]) -> str:
    """Compare ``records`` with ``preset``'s golden records for platform ``name``: exactly if
    that platform's are recorded, else within the tolerance of the nearest. Says which."""
    path = golden_file(name, preset)
    if path.exists():
        assert_identical(records, json.loads(path.read_text()))
        return f"identical to {path.parent.name}"
    nearest = nearest_platform(name, preset)
    assert nearest is not None, f"no golden records of {preset} on any platform"
    golden = json.loads(golden_file(nearest, preset).read_text())
    horizon, rtol = LOOSE.get(preset, (math.inf, RTOL))
    assert_close(records, golden, horizon, rtol)
    return f"within rtol {rtol} of {nearest}"


LEVELS_HERE = machine_levels()


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS_HERE)
@pytest.mark.parametrize("preset", PRESETS)
def test_preset_logs_the_golden_records(preset: str, level: str, tmp_path: Path) -> None:
    name, records = records_at(level, preset, tmp_path)
    if level != NATIVE:
        assert _fields(name)["numpy"] == level, f"numpy did not dispatch to {level}: {name}"
        assert _fields(name)["aten"] == TORCH_CAPABILITY[level], f"torch not at {level}: {name}"
    print(f"{preset} at {level}: {check(name, preset, records)}")


# The tolerance path, on a platform with records: a step one ulp larger (delta's next float
# up) is another processor's kind of difference and must pass; a changed discount must fail.
ULP_DELTA = repr(math.nextafter(0.01, 1.0))


@pytest.mark.slow
def test_the_tolerance_passes_a_one_ulp_larger_step_and_fails_a_changed_discount(
    tmp_path: Path,
) -> None:
    level = LEVELS_HERE[0]
    name, ulp = records_at(level, "demo", tmp_path, [f"algo.delta={ULP_DELTA}"])
    golden = json.loads(golden_file(name, "demo").read_text())
    with pytest.raises(AssertionError):
        assert_identical(ulp, golden)  # the larger step moved some bits
    assert_close(ulp, golden)
    _, discount = records_at(level, "demo", tmp_path, ["algo.gamma=0.98"])
    with pytest.raises(AssertionError, match="rtol"):
        assert_close(discount, golden)


def test_the_nearest_platform_prefers_the_same_machine_packages_and_levels() -> None:
    recorded = sorted(d.name for d in GOLDEN_DIR.iterdir() if (d / "demo.json").exists())
    for name in recorded:  # a recorded platform is its own nearest
        assert nearest_platform(name, "demo") == name
    f = _fields(recorded[0])
    other_vendor = "-".join([f["machine"], "GenuineIntel", f["numpy"], f["aten"], f["packages"]])
    chosen = _fields(nearest_platform(other_vendor, "demo"))
    assert (chosen["numpy"], chosen["aten"]) == (f["numpy"], f["aten"])


def _child(level: str, out: Path, preset: str, extra: list[str]) -> None:
    """Run in a child process with ``level``'s variables: write its platform and records."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        records = preset_records(preset, Path(tmp), extra)
    out.write_text(json.dumps({"platform": platform_name(), "records": records}) + "\n")


def record(presets: list[str]) -> None:
    """Write the golden records of ``presets`` at every level this machine can run."""
    import tempfile

    for level in LEVELS_HERE:
        for preset in presets:
            with tempfile.TemporaryDirectory() as tmp:
                name, records = records_at(level, preset, Path(tmp))
            path = golden_file(name, preset)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(records, indent=None) + "\n")
            print(f"{path.relative_to(ROOT)}: {len(records)} jobs", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--record", action="store_true", help="record the golden records")
    parser.add_argument("--platform", action="store_true", help="print the levels' platforms")
    parser.add_argument("--child", metavar="LEVEL", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--name-only", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("presets", nargs="*")
    args, extra = parser.parse_known_args()
    if args.child and args.name_only:
        print(platform_name())
    elif args.child:
        _child(args.child, args.out, args.presets[0], [*args.presets[1:], *extra])
    elif args.record:
        record(args.presets or PRESETS)
    elif args.platform:
        for level in LEVELS_HERE:
            env = {**os.environ, **LEVELS.get(level, {})}
            command = [sys.executable, __file__, "--child", level, "--name-only"]
            name = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
            print(f"golden records checked at {level}: {name.stdout.strip()}")
    else:
        parser.print_help()


if __name__ == "__main__":
    main()
