"""The generated pages: tools/bench_record.py records a script's output with its machine, commit
and date; tools/benchmarks_md.py and tools/reproduction_md.py write docs/benchmarks.md and
docs/reproduction.md from such records and the report's claims.json, and the committed pages
are what they write from the committed files."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import bench_record  # noqa: E402
import benchmarks_md  # noqa: E402
import reproduction_md  # noqa: E402

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _record(script: str, output: str, **changes: object) -> dict[str, object]:
    record = {"script": script, "args": ["--reps", "2"], "command": f"python {script} --reps 2",
              "output": output, "seconds": 12.5, "date": "2030-01-02T03:04:05+00:00",
              "commit": COMMIT, "local_changes": False,
              "machine": {"cpu": "Test CPU 9000", "cores": 3, "memory_gib": 7.5,
                          "load_1min": 0.25, "python": "3.11.7"},
              "versions": {"numpy": "9.9.9"}}  # fmt: skip
    return record | changes


def test_the_scripts_make_bench_runs_are_read_from_the_makefile(tmp_path) -> None:
    scripts = bench_record.make_bench_scripts()
    assert scripts[0] == "benchmarks/targets.py" and len(scripts) == len(set(scripts)) >= 8
    assert all((ROOT / s).is_file() for s in scripts)
    makefile = tmp_path / "Makefile"
    makefile.write_text(
        "x:\n\t$(PY) benchmarks/no.py\n\nbench: setup\n\t$(PY) -m pip install q\n"
        "\t$(PY) benchmarks/a.py\n\t$(PY) benchmarks/b.py --fast\n\n"
        "mutate:\n\t$(PY) benchmarks/c.py\n"
    )
    assert bench_record.make_bench_scripts(makefile) == ["benchmarks/a.py", "benchmarks/b.py"]


def test_a_record_holds_the_output_machine_commit_and_date(tmp_path, capsys) -> None:
    script = tmp_path / "bench_x.py"
    script.write_text("import sys\nprint('rows', sys.argv[1:])\nprint('ms 4.25')\n")
    path = bench_record.record(str(script), ["--n", "3"], tmp_path / "results")
    assert path == tmp_path / "results" / "bench_x.json"
    rec = json.loads(path.read_text())
    assert rec["output"] == "rows ['--n', '3']\nms 4.25"
    assert "ms 4.25" in capsys.readouterr().out  # echoed as it ran
    assert rec["command"] == f"python {script} --n 3" and rec["args"] == ["--n", "3"]
    assert re.fullmatch(r"[0-9a-f]{40}", rec["commit"]) and isinstance(rec["local_changes"], bool)
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", rec["date"])
    assert rec["machine"]["cores"] >= 1 and rec["machine"]["cpu"]
    assert rec["versions"]["numpy"]
    failing = tmp_path / "bench_fail.py"
    failing.write_text("raise SystemExit(3)\n")
    with pytest.raises(SystemExit, match="exit status 3"):
        bench_record.record(str(failing), [], tmp_path / "results")
    assert not (tmp_path / "results" / "bench_fail.json").exists()
    named = bench_record.record(str(script), ["--n", "4"], tmp_path / "results", "bench_x_four")
    assert named.name == "bench_x_four.json" and path.exists()  # beside the script's own
    found = benchmarks_md.records(tmp_path / "results")
    assert found[str(script)]["args"] == ["--n", "3"] and found["bench_x_four"]["args"][1] == "4"
    for bad in (["--name", "../x", "benchmarks/targets.py"], ["--all", "--name", "x"]):
        with pytest.raises(SystemExit):
            bench_record.main(bad)
    assert "--name" in capsys.readouterr().err


def test_the_benchmarks_page_shows_each_record_and_says_what_is_missing(tmp_path) -> None:
    (tmp_path / "benchmarks").mkdir()
    for name in ("a", "b"):
        (tmp_path / "benchmarks" / f"{name}.py").write_text(
            f'"""Times {name} against\nits peer.\n\nMore."""\n'
        )
    found = {"benchmarks/a.py": _record("benchmarks/a.py", "ours 812,345 steps/s")}
    scripts = ["benchmarks/a.py", "benchmarks/b.py"]
    sections = [benchmarks_md.section(s, found.get(s), tmp_path) for s in scripts]
    assert sections[0].splitlines()[:3] == ["## `a.py`", "", "Times a against its peer."]
    assert "```text\nours 812,345 steps/s\n```" in sections[0]
    assert (
        f"Recorded 2030-01-02T03:04:05+00:00 on Test CPU 9000 (3 cores, 7.5 GiB, load 0.25 as it "
        f"started), commit {COMMIT}, in 12.5 s; `python benchmarks/a.py --reps 2`; numpy 9.9.9."
    ) in sections[0]
    assert "Not recorded: `python tools/bench_record.py benchmarks/b.py`" in sections[1]
    assert "812,345" not in sections[1]
    dirty = benchmarks_md.provenance(_record("benchmarks/a.py", "", local_changes=True))
    assert f"commit {COMMIT} with local changes" in dirty
    page = benchmarks_md.render(["benchmarks/targets.py"], {}, "benchmarks/results")
    assert "from `benchmarks/results/*.json` (0 of 1 scripts recorded)" in page
    assert "## Long measurements" not in page


def test_a_record_of_a_script_make_bench_does_not_run_is_a_long_measurement() -> None:
    long = {"benchmarks/reproduction_ab.py": _record("benchmarks/reproduction_ab.py", "all 0.4x")}
    page = benchmarks_md.render(["benchmarks/targets.py"], long, "benchmarks/results")
    head, tail = page.split("## Long measurements\n", 1)
    assert "reproduction_ab" not in head
    assert tail.count("### `reproduction_ab.py`") == 1 and "```text\nall 0.4x\n```" in tail


def test_the_benchmarks_page_is_what_its_generator_writes() -> None:
    results = bench_record.RESULTS
    expected = benchmarks_md.render(
        bench_record.make_bench_scripts(), benchmarks_md.records(results), "benchmarks/results"
    )
    assert (ROOT / "docs" / "benchmarks.md").read_text() == expected, (
        "docs/benchmarks.md is stale: run python tools/benchmarks_md.py"
    )


def _test(figure: str, claim: str, variant: str, verdict: str, effect: float) -> dict[str, object]:
    return {"figure": figure, "claim": claim, "variant": variant, "reference": "vanilla",
            "env": "CartPole-v0", "criterion": "converges faster", "metric": "auc",
            "seeds": 7, "iterations": 11, "margin": 10.0, "effect": effect,
            "ci_low": effect - 2.5, "ci_high": effect + 2.5, "confidence": 0.95,
            "p_holm": 0.0123, "verdict": verdict, "claim_verdict": verdict}  # fmt: skip


def test_the_claims_tables_come_from_the_claims_file(tmp_path) -> None:
    tests = [
        _test("fig3_2", "WGPPI is faster", "wgppi", "supported", 24.25),
        _test("fig4_2", "A helps", "hier_wgppi", "undecided", -3.5),
        _test("fig4_2", "B helps", "hier_wgppi_control", "not supported", float("nan")),
    ]
    (tmp_path / "fig3_2_full.png").write_bytes(b"png")
    (tmp_path / "fig2_3_full.png").write_bytes(b"png")
    page = reproduction_md.figures({"commits": [COMMIT], "tests": tests}, tmp_path)
    assert page.count("### ") == 3  # the two figures of the file, and Fig. 2.3's image
    assert "![Fig. 3.2: WGPPI vs vanilla TRPO on CartPole-v0, regenerated](fig3_2_full.png)" in page
    assert (
        "| wgppi vs vanilla | CartPole-v0 | 7 | 11 | converges faster | auc | 10 | "
        "24.2 [21.8, 26.8] (95% CI) | 0.0123 | **supported** | **supported** |"
    ) in page
    fig4_2 = page.split("### Fig. 4.2")[1].split("### ")[0]
    assert fig4_2.index("*A helps*") < fig4_2.index("*B helps*") and "_full.png" not in fig4_2
    assert "| – [–, –] (95% CI) |" in fig4_2 and "**not supported**" in fig4_2
    assert "No primary test of a claim in this file." in page.split("### Fig. 2.3")[1]
    source = reproduction_md.provenance({"commits": [COMMIT]}, "x/claims.json")
    assert source.startswith(f"From `x/claims.json`: runs at commit {COMMIT}")
    named = reproduction_md.provenance({"commits": [], "machine": "M", "date": "D"}, "y")
    assert named == "From `y`: runs at commit unknown, on M on D."


def test_a_presets_description_is_its_opening_comment(tmp_path) -> None:
    preset = tmp_path / "p.yaml"
    preset.write_text(
        "# @package _global_\n# Search over Alg. 4's k\n# and |b|; then more.\nx: 1\n"
    )
    assert reproduction_md._comment(preset) == "Search over Alg. 4's k and \\|b\\|"


def test_the_reproduction_page_is_what_its_generator_writes() -> None:
    claims = json.loads(reproduction_md.CLAIMS.read_text())
    if any(reproduction_md._commit_date(c) is None for c in claims["commits"]):
        pytest.skip("the runs' commit is not in this clone's history (a shallow clone)")
    expected = reproduction_md.render(
        claims,
        "docs/claims_full.json",
        [],
        reproduction_md.presets(ROOT / "conf"),
        reproduction_md.usage(),
        ROOT / "docs",
    )
    page = (ROOT / "docs" / "reproduction.md").read_text()
    assert page == expected, "docs/reproduction.md is stale: run python tools/reproduction_md.py"
    assert "`fig3_1` | Fig. 3.1: KNN baseline vs vanilla TRPO |" in page
    results, both = page.split("## The same claims at two dispatch levels", 1)
    knn = sum(t["variant"] == "knn" for t in claims["tests"])
    assert results.count("| knn vs vanilla |") == both.count("| knn vs vanilla |") == knn
    assert "| X86_V3: effect [CI], Holm p: verdict |" in both and "| agree |" in both


def test_the_levels_section_says_when_none_is_recorded(tmp_path) -> None:
    assert "No comparison across dispatch levels" in reproduction_md.levels(tmp_path)
    (tmp_path / "claims_levels.md").write_text("# Title\n\nbody | agree |\n")
    section = reproduction_md.levels(tmp_path)
    assert section.startswith("body | agree |\n\nTo rerun it")
    assert section.count("./reproduce.sh full") == 2 and "tools/claims_levels.py X86_V3=" in section
    assert 'ATEN_CPU_CAPABILITY="default"' in section  # X86_V2's pins, as the golden records'


def test_the_readmes_claims_table_is_the_generators() -> None:
    claims = json.loads(reproduction_md.CLAIMS.read_text())
    readme = reproduction_md.README.read_text()
    table = reproduction_md.headline(claims["tests"])
    assert reproduction_md.with_headline(readme, table) == readme, (
        "README.md's claims table is stale: run python tools/reproduction_md.py"
    )
    pairs = {(t["figure"], t["claim"], t["variant"]) for t in claims["tests"]}
    assert table.count("\n| ") == len(pairs) >= 5  # one row per claim and pair


def test_the_headline_has_one_row_per_claim_and_pair_with_its_verdict() -> None:
    tests = [
        _test("beyond_reinforce_wgppi", "W helps R", "wgppi_reinforce", "supported", 9.5),
        _test("fig3_2", "WGPPI is faster", "wgppi", "supported", 24.25),
        _test("fig4_2", "A helps", "hier_wgppi", "undecided", -3.5),
        _test("fig4_2", "A helps", "hier_wgppi", "undecided", -1.0),  # another env or metric
        _test("fig4_2", "A helps", "hier_wgppi_control", "not supported", 2.0),
        _test("fig4_2", "B helps", "hier_wgppi_control", "not supported", float("nan")),
    ]
    rows = reproduction_md.headline(tests).splitlines()[2:]
    assert rows == [
        "| Fig. 3.2 | WGPPI is faster | wgppi vs vanilla | 7 | **supported** |",
        "| Fig. 4.2 | A helps | hier_wgppi vs vanilla | 7 | undecided |",
        "| Fig. 4.2 | A helps | hier_wgppi_control vs vanilla | 7 | **not supported** |",
        "| Fig. 4.2 | B helps | hier_wgppi_control vs vanilla | 7 | **not supported** |",
        "| Beyond the thesis | W helps R | wgppi_reinforce vs vanilla | 7 | **supported** |",
    ]  # the thesis's figures first, in the catalog's order, whatever the file's
    start, end = reproduction_md.README_MARKS
    assert (
        reproduction_md.with_headline(f"a\n{start}\nold\n{end}\nb", "T")
        == f"a\n{start}\nT\n{end}\nb"
    )
    with pytest.raises(SystemExit, match="lacks the lines"):
        reproduction_md.with_headline("no marks", "T")


def _targets():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import targets

    return targets


def test_the_readmes_performance_table_is_the_targets_record() -> None:
    """README.md's table is what the generator makes of the committed targets.py record (or,
    without one, says how to make it)."""
    rec = benchmarks_md.records(bench_record.RESULTS).get(benchmarks_md.TARGETS)
    table = benchmarks_md.targets_table(rec)
    readme = benchmarks_md.README.read_text()
    assert benchmarks_md.with_targets(readme, table) == readme, (
        "README.md's performance table is stale: run python tools/benchmarks_md.py"
    )
    if rec is None:
        assert table == (
            "Not recorded: `python tools/bench_record.py benchmarks/targets.py` runs it and "
            "records it."
        )


def test_the_targets_table_becomes_a_markdown_table_row_for_row() -> None:
    targets = _targets()
    rows = [
        targets.compared("default run vs sb3-contrib TRPO, in-run", 250e3, 2e3, 100, "/s", True),
        ("  the same, whole process", "9,000 /s", "-", "-", ">= 30x", targets.SKIPPED),
        targets.compared("start-up vs importing torch", 2.5, 2.0, 1.5, "s", rate=False),
    ]
    output = "some preamble\n" + targets.table(rows) + "\n\nafter the table"
    md = benchmarks_md.targets_table(_record(benchmarks_md.TARGETS, output))
    lines = md.splitlines()
    assert lines[0].startswith("Speed targets (`benchmarks/targets.py`")
    assert "2030-01-02T03:04:05+00:00 on Test CPU 9000 (3 cores)" in lines[0] and not lines[1]
    assert lines[2:7] == [
        "| measure | ours | peer | ratio | target | met |",
        "|---|---|---|---|---|---|",
        "| default run vs sb3-contrib TRPO, in-run | 250,000 /s | 2,000 /s | 125.0x | >= 100x "
        "| yes |",
        "| the same, whole process | 9,000 /s | - | - | >= 30x | skipped: pip install '.[bench]' |",
        "| start-up vs importing torch | 2.50 s | 2.00 s | 1.25x | <= 1.5x | yes |",
    ]
    assert len(lines) == 7 and COMMIT[:7] not in md
    start, end = benchmarks_md.README_MARKS
    readme = f"a\n{start}\nold\n{end}\nb"
    assert benchmarks_md.with_targets(readme, "T") == f"a\n{start}\nT\n{end}\nb"
    with pytest.raises(SystemExit, match="lacks the lines"):
        benchmarks_md.with_targets("no marks", "T")


def test_a_target_row_says_whether_it_is_met() -> None:
    targets = _targets()
    assert targets.compared("r", 99.0, 1.0, 100, "/s", rate=True)[3:] == ("99.0x", ">= 100x", "no")
    assert targets.compared("t", 3.0, 1.0, 3, "s", rate=False)[3:] == ("3.00x", "<= 3x", "yes")


@pytest.mark.slow
def test_without_sb3_the_default_run_rows_say_how_to_install_it(monkeypatch) -> None:
    """The peer rows run without the optional peers: ours is measured (a real one-iteration
    default run), the peer's cells say how to install it."""
    targets = _targets()
    monkeypatch.setitem(sys.modules, "sb3_contrib", None)  # its import fails
    assert not targets.has_sb3()
    rows = targets.against_sb3(iterations=1, peer_iterations=1, reps=1)
    assert [r[5] for r in rows] == [targets.SKIPPED] * 2
    assert [r[2] for r in rows] == ["-", "-"]
    assert all(float(r[1].split()[0].replace(",", "")) > 0 for r in rows)


def test_the_ppo_floor_counts_each_product_of_a_rollout_and_its_update() -> None:
    """The zoo's CartPole-v1 PPO: 8 envs x 32 steps, one minibatch of 256, 20 epochs, two
    64-64 MLPs. Per minibatch step and MLP 3 forward, 3 weight-gradient and 2 input-gradient
    products; acting, 3 per MLP and env step."""
    targets = _targets()
    zoo = targets.anchor_ppo.ZOO["CartPole-v1"]
    shapes = targets.ppo_products(zoo, 4, 2)
    assert len(shapes) == 2 * 20 * 8 + 2 * 3 * 32
    assert (
        shapes.count((256, 64, 64)) == 2 * 20 * 2
    )  # the hidden layer forward, its input's gradient
    assert shapes.count((64, 256, 64)) == 2 * 20  # the hidden layer's weight gradient
    assert shapes.count((256, 2, 64)) == shapes.count((256, 1, 64)) == 20  # the heads' inputs'
    assert shapes.count((8, 4, 64)) == 2 * 32  # acting: the first layer of each MLP


def test_the_card_floor_takes_each_sweeps_slowest_group(tmp_path) -> None:
    """Three card sweeps (two groups each, every seed's done.json giving its group's wall
    time): the floor's training is the median over the sweeps of each one's slowest group."""
    import json

    for k, walls in enumerate([(2.0, 3.0), (1.0, 5.0), (4.0, 4.5)]):
        for seed, wall in enumerate(walls):
            run = tmp_path / "runs" / "multirun" / "2030-01-01" / f"0{k}-00-00" / f"{seed}_seed"
            run.mkdir(parents=True)
            summary = {"env_steps": 1, "episodes": 1, "return_mean": 0.0, "wall_time": wall}
            (run / "done.json").write_text(json.dumps({"summary": summary}))
    assert _targets().card_training_seconds(tmp_path) == 4.5


def test_the_swimmer_ceiling_replays_the_sampled_steps() -> None:
    """The Swimmer row's ceiling steps the sampler's own states and actions: replayed on sub-envs
    seeded alike, every sub-env ends where the sampler's did."""
    import numpy as np
    import torch

    from hrl_trpo.config import EnvConfig
    from hrl_trpo.core.policies import GaussianMLP
    from hrl_trpo.envs.sampler import Sampler
    from hrl_trpo.envs.vector import make_vector_env

    targets = _targets()
    cfg, seeds = EnvConfig(id="Swimmer-v5", max_episode_steps=20), [4, 5, 6]
    policy = GaussianMLP(8, 2)
    act = policy.batch_actor(
        policy.init_params(torch.Generator().manual_seed(0)), np.random.default_rng(0)
    )
    played = make_vector_env(cfg, seeds)
    episodes = [e for _, e in Sampler(played, [act], 60)]
    assert [e.steps for e in episodes] == [20, 20, 20]
    replayed = make_vector_env(cfg, seeds)
    assert targets.bare_mj_steps(replayed, [e.actions for e in episodes]) > 0
    for ours, bare in zip(played.datas, replayed.datas, strict=True):
        assert np.array_equal(ours.qpos, bare.qpos) and np.array_equal(ours.qvel, bare.qvel)


def test_the_group_profile_finds_the_loops_sampler_and_splits_its_time() -> None:
    """profile_group reads the sampler's time where the loop enters it (stretch by stretch), and
    its parts (play loop, actors, sub-envs, bookkeeping) add up to it."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import profile_group

    stats = profile_group.profile("fig3_2", ["vanilla"], seeds=2, iterations=2)
    split = profile_group.sampler_split(stats)
    assert 0 < split["sampler"] < stats.total_tt  # type: ignore[attr-defined]
    parts = split["play"] + split["actors"] + split["envs"] + split["own"]
    assert split["play"] > 0 and parts == pytest.approx(split["sampler"])


def test_the_anchor_keeps_each_seed_and_reads_it_back_for_the_same_sides(tmp_path, monkeypatch):
    """anchor_ppo --keep: a seed's sides are kept once run and read back unchanged rather than
    run again; a kept seed without a side this run needs (sb3's) is run again."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import anchor_ppo

    zoo = anchor_ppo.Zoo(2, 1, anchor_ppo.ZOO["CartPole-v1"].algo)
    sides, read = anchor_ppo.both_sides("CartPole-v1", zoo, 3, False, tmp_path)
    assert not read and list(sides) == ["ours"] and len(sides["ours"].ended) > 0
    monkeypatch.setattr(anchor_ppo, "ours", lambda *a: pytest.fail("a kept seed ran again"))
    again, read = anchor_ppo.both_sides("CartPole-v1", zoo, 3, False, tmp_path)
    assert read and np.array_equal(again["ours"].returns, sides["ours"].returns)
    assert again["ours"].cpu == sides["ours"].cpu
    ran = []
    monkeypatch.setattr(anchor_ppo, "ours", lambda *a: ran.append(a) or sides["ours"])
    monkeypatch.setattr(anchor_ppo, "sb3", lambda *a: sides["ours"])
    both, read = anchor_ppo.both_sides("CartPole-v1", zoo, 3, True, tmp_path)
    assert not read and ran and list(both) == ["ours", "sb3"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["CartPole-v1_1_seed3.npz"]


def test_without_sb3_the_ppo_row_measures_ours_and_says_how_to_install_it(monkeypatch) -> None:
    """The PPO rows without stable-baselines3: our in-run rate (a real one-rollout run) and the
    floor's, the peer's cells skipped with the install line."""
    targets = _targets()
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # its import fails
    rows = targets.ppo_against_sb3(iterations=1, reps=1)
    assert [r[0].split()[0] for r in rows] == ["PPO", "its"]
    for _, ours, peer, ratio, target, met in rows:
        assert (peer, ratio, target, met) == ("-", "-", ">= 20x", targets.SKIPPED)
        assert float(ours.split()[0].replace(",", "")) > 0
    ours, floor = (float(r[1].split()[0].replace(",", "")) for r in rows)
    assert floor > ours  # the products alone are a part of what our run computes


def test_the_combined_reports_command_names_the_claims_files_figures_in_the_catalogs_order():
    """The reproduction page's command reports every figure the claims file holds, each by the
    glob of its key, thesis figures first, wrapped into continued lines."""
    tests = [{"figure": f} for f in ("beyond_ppo_knn", "fig3_4", "fig2_3", "fig3_4", "fig3_1")]
    command = reproduction_md.combined_report(tests, width=40)
    assert command.replace(" \\\n    ", " ").split() == [
        "hrl-trpo-report", "fig2_3*", "fig3_1*", "fig3_4*", "beyond_ppo_knn*", "name=full_claims"
    ]  # fmt: skip
    assert all(len(line) <= 40 for line in command.splitlines())


def test_the_anchor_refuses_a_keep_it_cannot_write_in_before_it_runs(tmp_path) -> None:
    """--keep naming a file: one line, exit 2, before any seed runs; the file as it was."""
    import subprocess

    taken = tmp_path / "taken"
    taken.write_text("mine")
    cmd = [sys.executable, str(ROOT / "benchmarks" / "anchor_ppo.py"), "--keep", str(taken)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"--keep {taken}: not a folder" in out.stderr.strip().splitlines()[-1]
    assert taken.read_text() == "mine"


def test_the_guides_zoo_command_is_the_anchors_cartpole_setting() -> None:
    """docs/algorithms.md's ``algo=ppo_rollout`` command composes to the settings the anchor
    compares with sb3's PPO (``anchor_ppo.ZOO``): what the guide tells a user to run is what
    was matched."""
    import re

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import anchor_ppo

    text = (ROOT / "docs" / "algorithms.md").read_text()
    found = re.search(r"```bash\n(python -m hrl_trpo algo=ppo_rollout .*?)```", text, re.S)
    assert found, "docs/algorithms.md lost its algo=ppo_rollout command"
    args = found.group(1).replace("\\\n", " ").split()[3:]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=args)
    zoo = anchor_ppo.ZOO["CartPole-v1"]
    assert (cfg.env.id, cfg.env.num_envs) == ("CartPole-v1", zoo.envs)
    assert cfg.iterations == zoo.iterations
    assert OmegaConf.to_object(cfg.algo) == zoo.algo


def test_the_knn_row_times_the_reference_commits_baseline_and_refuses_other_bits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """targets.py's KNN row times the reference commit's own ``knn_baseline`` (read from git)
    beside ours on one batch, and stops rather than compare a baseline that finds other bits."""
    targets = _targets()
    reference = targets.reference_baselines()
    if reference is None:
        pytest.skip("the reference commit is not in this clone (a shallow clone)")
    assert reference.__name__ == "reference_baselines" and reference.knn_baseline is not None
    row = targets.knn_against_reference(1)
    assert row[0].startswith("KNN baseline") and row[4] == "<= 1.02x" and row[5] in ("yes", "no")
    assert row[1].endswith(" ms") and row[2].endswith(" ms") and row[3].endswith("x")
    monkeypatch.setattr(targets, "knn_baseline", lambda obs, q, *settings: q + 1e-12)
    with pytest.raises(SystemExit, match="differs from the reference's"):
        targets.knn_against_reference(1)


def test_the_knn_row_says_it_is_skipped_where_git_has_no_reference(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    targets = _targets()
    monkeypatch.setattr(targets, "REFERENCE", "0" * 40)  # a commit no clone has
    assert targets.reference_baselines() is None
    row = targets.knn_against_reference(1)
    assert row[1].endswith(" ms") and row[2:4] == ("-", "-")
    assert row[5] == "skipped: the reference is not in git here"


@pytest.mark.parametrize("bad", [["--card-runs", "0"], ["--reps", "-2"], ["--knn-rounds", "0"]])
def test_targets_refuses_a_count_below_one_before_it_measures(
    bad: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every option of targets.py is a count: one below 1 is refused in one line naming it,
    before any row is measured."""
    targets = _targets()
    monkeypatch.setattr(sys, "argv", ["targets.py", *bad])
    monkeypatch.setattr(targets, "against_sb3", lambda *a: pytest.fail("measured a row"))
    with pytest.raises(SystemExit) as exit_info:
        targets.main()
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"targets.py: error: {bad[0]} {bad[1]}: give at least 1"
    )
