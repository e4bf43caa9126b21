"""docs/configuration.md's reference is what tools/config_md.py generates from the schemas, and
it lists every field of every schema, in the section of its schema, with its default."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import sys
from pathlib import Path

import pytest

from hrl_trpo import config
from hrl_trpo.report.config import ReportConfig

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("config_md", ROOT / "tools" / "config_md.py")
config_md = importlib.util.module_from_spec(spec)
sys.modules["config_md"] = config_md
spec.loader.exec_module(config_md)

PAGE = (ROOT / "docs" / "configuration.md").read_text()
ROW = re.compile(r"^\| `([\w.]+)` \| [^|]*(?:\\\|[^|]*)* \| ([^|]+) \|", re.MULTILINE)


def sections() -> dict[str, dict[str, str]]:
    """``heading -> {key: default cell}`` of the reference's ``###`` sections."""
    reference = PAGE.partition(config_md.BEGIN)[2].partition(config_md.END)[0]
    out = {}
    for block in reference.split("\n### ")[1:]:
        heading, _, body = block.partition("\n")
        out[heading] = {m.group(1): m.group(2).strip() for m in ROW.finditer(body)}
    return out


def test_the_committed_page_is_what_the_generator_writes() -> None:
    assert config_md.render(PAGE) == PAGE, "run: python tools/config_md.py"


@pytest.mark.parametrize(
    ("heading", "schema", "prefix"),
    [
        ("Top level: `Config`", config.Config, ""),
        ("`policy.`: `PolicyConfig`", config.PolicyConfig, "policy."),
        ("`env.`: `EnvConfig`", config.EnvConfig, "env."),
        ("Every `algo=`: `AlgoConfig`", config.AlgoConfig, "algo."),
        ("The report: `ReportConfig`", ReportConfig, ""),
    ],
)
def test_every_field_of_a_schema_is_in_its_section(heading, schema, prefix) -> None:
    """A section of every key of its schema, each at its default."""
    rows = sections()[heading]
    fields = [f for f in dataclasses.fields(schema) if f.name not in ("algo", "env", "policy")]
    assert list(rows) == [prefix + f.name for f in fields]
    for f in fields:
        assert rows[prefix + f.name] == config_md.default_text(f)


FAMILY_HEADINGS = {
    config.AlgoConfig: "Every `algo=`: `AlgoConfig`",
    config.StepConfig: "Every TRPO `algo=`: `StepConfig`",
    config.FirstOrderConfig: "Every first-order `algo=`: `FirstOrderConfig`",
}


def section_of(found: dict[str, dict[str, str]], schema: type) -> dict[str, str]:
    """The rows of ``schema``'s section: headed by its ``algo=`` choice, or its family's."""
    if schema in FAMILY_HEADINGS:
        return found.get(FAMILY_HEADINGS[schema], {})
    return next((rows for h, rows in found.items() if f"`algo={schema.name}`" in h.split(", ")), {})


def test_each_family_has_its_section() -> None:
    found = sections()
    for heading in FAMILY_HEADINGS.values():
        assert heading in found, heading
    reinforce = next(h for h in found if "`algo=reinforce`" in h)
    assert found[reinforce] == {}  # REINFORCE: the first-order keys, none of its own


SCHEMAS = {**config.ALGO_SCHEMAS, **config.ROLLOUT_SCHEMAS}


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_algorithms_keys_are_its_section_and_its_bases(name: str) -> None:
    """An algorithm's section and those of the schemas it extends hold each of its fields, the
    nearest at the schema's own default (``algo.name`` is the ``algo=`` choice itself)."""
    found = sections()
    schema = chain = SCHEMAS[name]
    keys: dict[str, str] = {}
    while True:
        for key, default in section_of(found, chain).items():
            keys.setdefault(key, default)
        if chain is config.AlgoConfig:
            break
        chain = config_md._base(chain)
    defaults = {f"algo.{f.name}": config_md.default_text(f) for f in dataclasses.fields(schema)}
    assert keys.pop("algo.name") == "(required)" and defaults.pop("algo.name") == f"`{name}`"
    assert keys == defaults


def test_notes_and_sources_come_from_the_schemas_comments_and_docstrings() -> None:
    step = sections()["Every TRPO `algo=`: `StepConfig`"]
    assert step["algo.cg_damping"] == "`1e-05`"
    gamma = next(line for line in PAGE.splitlines() if line.startswith("| `algo.gamma` |"))
    assert "the thesis does not give gamma" in gamma and "[reading](readings.md#" in gamma
    knn = next(line for line in PAGE.splitlines() if line.startswith("| `algo.k` |"))
    assert "thesis 3.2" in knn and "eq. 3.6" in knn


def test_field_comments_are_read_beside_and_above_a_field() -> None:
    source = (
        "class A:\n"
        "    x: int = 1  # beside x\n"
        "    # above y,\n"
        "    # two lines\n"
        "    y: float = 2.0\n"
        "    z: str = 'z'\n"
    )
    assert config_md.field_comments(source) == {
        ("A", "x"): "beside x",
        ("A", "y"): "above y, two lines",
    }


def test_a_page_without_the_markers_is_refused() -> None:
    with pytest.raises(SystemExit, match="markers"):
        config_md.render("# Configuration\n")
