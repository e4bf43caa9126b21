"""Where a seed group's time goes: one group of a figure's runs trained under cProfile, with the
share of its time in the lockstep sampler (``Sampler``), split into the compiled play loop
(the actors and the sub-envs' steps of CartPole and Acrobot runs, many steps a call), the
actors' calls and the sub-envs' steps and resets outside it, and the sampler's own
bookkeeping, then the functions with the most time of their own.

cProfile's per-call overhead inflates Python-heavy code (the sampler's bookkeeping above all),
so these shares say where to look, not what a change would save: time a change with
``bench_groups.py``.

Usage: python benchmarks/profile_group.py [--figure fig3_2] [--algos vanilla wgppi] [--seeds 25]
       [--iterations 100] [--top 15]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import site
import sysconfig
import tempfile
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.app.errors import one_line
from hrl_trpo.app.run import run_group
from hrl_trpo.config import CONF_DIR

ROOT = Path(__file__).resolve().parent.parent
SAMPLER = ("sampler.py", {"__iter__", "stretches"})
"""The sampler's file, and its entries (iterating a ``Sampler``, episode by episode or stretch by
stretch: the loop's way)."""
ENV_CALLS = {"step", "reset"}
"""The sampler's calls into its sub-envs."""
ACTOR_CALLS = {"__call__", "<lambda>"}
"""The sampler's calls of its actors (one call a step for all the playing runs)."""
PLAY_CALLS = {"play"}
"""The sampler's calls of the compiled play loop (actors and sub-envs' steps together)."""


def profile(figure: str, algos: list[str], seeds: int, iterations: int) -> pstats.Stats:
    """The stats of one group of ``seeds`` runs of each of ``algos`` under ``figure``."""
    its = f"iterations={iterations}"
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        try:
            cfgs = [
                compose("config", overrides=[f"experiment={figure}", f"algo={a}", f"seed={s}", its])
                for s in range(seeds)
                for a in algos
            ]
        except (HydraException, OmegaConfBaseException) as e:  # a bad figure or algorithm name
            raise SystemExit(f"profile_group: {one_line(e)}") from None
    with tempfile.TemporaryDirectory() as tmp:
        profiler = cProfile.Profile()
        profiler.enable()
        results = run_group(cfgs, [Path(tmp) / str(r) for r in range(len(cfgs))])
        profiler.disable()
    failed = [r for r in results if isinstance(r, BaseException)]
    if failed:
        raise SystemExit(f"profile_group: a run failed: {failed[0]}")
    return pstats.Stats(profiler)


def sampler_split(stats: pstats.Stats) -> dict[str, float]:
    """Seconds in the sampler in all and in each of its parts, by its direct callees: the
    sub-envs' ``step``/``reset``, the actors' calls, and the rest (numpy, the episodes' records,
    dropping unneeded episodes) as its own bookkeeping."""
    table = stats.stats  # type: ignore[attr-defined]  # (file, line, name) -> (.., tt, ct, callers)
    keys = [k for k in table if k[0].endswith(SAMPLER[0]) and k[2] in SAMPLER[1]]
    if not keys:
        raise SystemExit("profile_group: the sampler never ran")
    total = sum(table[k][3] for k in keys)
    envs = actors = play = 0.0
    for (file, _, name), (_, _, _, _, callers) in table.items():
        if file.endswith(SAMPLER[0]):  # the sampler's own functions: inside its total already
            continue
        into = sum(c[3] for k, c in callers.items() if k[0].endswith(SAMPLER[0]))
        if name in ENV_CALLS:
            envs += into
        elif name in ACTOR_CALLS:
            actors += into
        elif name in PLAY_CALLS:
            play += into
    own = total - actors - envs - play
    return {"sampler": total, "play": play, "actors": actors, "envs": envs, "own": own}


def positive(text: str) -> int:
    """An argument that must be a whole number >= 1, refused in one line otherwise."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return int(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figure", default="fig3_2")
    parser.add_argument("--algos", nargs="+", default=["vanilla", "wgppi"])
    parser.add_argument("--seeds", type=positive, default=25)
    parser.add_argument("--iterations", type=positive, default=100)
    parser.add_argument("--top", type=positive, default=15)
    args = parser.parse_args()
    stats = profile(args.figure, args.algos, args.seeds, args.iterations)
    group = stats.total_tt  # type: ignore[attr-defined]
    print(
        f"{args.figure}: one group of {args.seeds} seeds x {' + '.join(args.algos)}, "
        f"{args.iterations} iterations: {group:.1f} s under cProfile"
    )
    split = sampler_split(stats)
    labels = {
        "sampler": "the lockstep sampler (Sampler), in all",
        "play": "  its compiled play loop (actors and steps)",
        "actors": "  its actors' calls",
        "envs": "  its sub-envs' steps and resets",
        "own": "  its own bookkeeping (numpy calls included)",
    }
    for key, label in labels.items():
        print(f"{label:<48}{split[key]:8.2f} s {100 * split[key] / group:6.1f}%")
    print(f"\nthe {args.top} functions with the most time of their own:")
    print(own_time_table(stats, args.top))


def own_time_table(stats: pstats.Stats, top: int) -> str:
    """pstats' table of the ``top`` functions by their own time, each file named from its
    package (this repository, site-packages, the standard library), not this machine's path."""
    out = io.StringIO()
    stats.stream = out  # type: ignore[attr-defined]  # where print_stats writes
    stats.sort_stats("tottime").print_stats(top)
    text = out.getvalue()
    roots = [*site.getsitepackages(), sysconfig.get_paths()["stdlib"], str(ROOT)]
    for root in sorted(roots, key=len, reverse=True):
        text = text.replace(root.rstrip("/") + "/", "")
    return text.rstrip()


if __name__ == "__main__":
    main()
