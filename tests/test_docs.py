"""The documentation: README.md stays a short user guide, every relative link in it and in
docs/*.md resolves to a file of the repository, no page names a commit, mkdocs.yml's nav
lists exactly the pages in docs/, and the site builds with ``mkdocs build --strict``."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
README_MAX_LINES = 250

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...
# A short commit id: a bare or backticked word of 7-12 lowercase hex digits with at least one
# digit and one letter (so neither a plain number nor a word like "defaced"); not part of a
# longer word, path, hex colour (#a1b2c3d4) or version.
HEX_WORD = re.compile(r"(?<![\w#./+-])[0-9a-f]{7,12}(?![\w/-])")
# A reference to the project's tracker, outside the repository: the word issue then a number.
TRACKER = re.compile(r"\bissues? #?\d+", re.IGNORECASE)


def pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def relative_links(text: str) -> list[str]:
    """The link targets of markdown ``text`` (links and images), outside code, that point into
    the repository: neither external (``https:``, ``mailto:``) nor a bare ``#anchor``."""
    prose = CODE_SPAN.sub("", FENCE.sub("", text))
    targets = [m.group(1) for m in LINK.finditer(prose)]
    return [t for t in targets if not EXTERNAL.match(t) and not t.startswith("#")]


def broken_links(page: Path, text: str) -> list[str]:
    """The relative links of ``text`` (as if it were ``page``) whose file does not exist."""
    broken = []
    for target in relative_links(text):
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            broken.append(target)
    return broken


def commit_ids(text: str) -> list[str]:
    return [w for w in HEX_WORD.findall(text) if re.search(r"\d", w) and re.search(r"[a-f]", w)]


def nav_pages(nav: object) -> list[str]:
    """Every page a mkdocs nav names, however nested (``- Title: page.md``, ``- page.md``)."""
    if isinstance(nav, str):
        return [nav]
    if isinstance(nav, list):
        return [page for item in nav for page in nav_pages(item)]
    if isinstance(nav, dict):
        return [page for value in nav.values() for page in nav_pages(value)]
    return []


def test_every_relative_link_resolves() -> None:
    checked = 0
    for page in pages():
        text = page.read_text()
        checked += len(relative_links(text))
        assert not broken_links(page, text), f"{page.relative_to(ROOT)}: broken links"
    assert checked > 50, f"only {checked} relative links found: is the link pattern right?"


def test_a_broken_link_is_found() -> None:
    text = "[a](docs/nowhere.md) ![b](docs/grid_beta.png) [c](README.md#x) `[d](no.md)` [e](#top)"
    assert broken_links(README, text) == ["docs/nowhere.md"]
    assert broken_links(DOCS / "index.md", "[r](../README.md) [s](sweeps.md#grid)") == []


def test_readme_is_a_short_guide() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    assert "make test" in README.read_text()  # CI (.ci/run) runs the README's test command


def test_no_page_names_a_commit() -> None:
    for page in pages():
        found = commit_ids(page.read_text())
        assert not found, f"{page.relative_to(ROOT)} names commits: {found[:5]}"


def test_nothing_points_to_the_tracker() -> None:
    """The project speaks for itself: no page, code, test or script refers to an issue."""
    files = [*pages(), ROOT / "reproduce.sh", ROOT / "Makefile"]
    for folder in (*CODE_DIRS, "tests"):
        files += [p for p in sorted((ROOT / folder).rglob("*")) if p.suffix in (".py", ".yaml")]
    for path in (p for p in files if p != Path(__file__)):  # this file's own examples
        found = TRACKER.findall(path.read_text())
        assert not found, f"{path.relative_to(ROOT)} refers to the tracker: {found[:5]}"
    assert TRACKER.findall("as in issue 29, Issues #3 and tissue 4") == ["issue 29", "Issues #3"]


CODE_DIRS = ("hrl_trpo", "hydra_plugins", "tools", "benchmarks", "conf")


def test_no_docstring_or_comment_names_a_commit() -> None:
    """The code speaks for itself as the pages do: no commit id in its text (a record of one
    belongs in the generated files, which carry their provenance)."""
    for folder in CODE_DIRS:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix not in (".py", ".yaml", ".sh"):
                continue
            found = commit_ids(path.read_text())
            assert not found, f"{path.relative_to(ROOT)} names commits: {found[:5]}"
    found = commit_ids((ROOT / "reproduce.sh").read_text())
    assert not found, f"reproduce.sh names commits: {found[:5]}"


def test_commit_ids_are_found_and_lookalikes_are_not() -> None:
    text = "at commit 27e9b31, `6e92e85` (b833cd8: the same), a7d5bdc+ and 0e32cfc."
    assert commit_ids(text) == ["27e9b31", "6e92e85", "b833cd8", "a7d5bdc", "0e32cfc"]
    lookalikes = (
        "#a1b2c3d4 colour, 1234567 steps, deadbeef, 1e100, torch2.13.0+cpu, "
        "x86_64-AuthenticAMD-X86_V4, runs/abc1234/ and docs/fig3_1_full.png"
    )
    assert commit_ids(lookalikes) == []


def test_mkdocs_nav_lists_exactly_the_docs_pages() -> None:
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    assert config["docs_dir"] == "docs" and config["site_name"]
    listed = nav_pages(config["nav"])
    assert len(listed) == len(set(listed)), "a page is listed twice"
    missing = sorted({p.name for p in DOCS.glob("*.md")} - set(listed))
    assert not missing, f"docs pages not in mkdocs.yml's nav: {missing}"
    absent = [p for p in listed if not (DOCS / p).is_file()]
    assert not absent, f"mkdocs.yml's nav lists pages that do not exist: {absent}"


def test_nav_pages_reads_nested_navs() -> None:
    nav = [{"Home": "index.md"}, {"Guide": [{"A": "a.md"}, "b.md", {"Sub": [{"C": "c/c.md"}]}]}]
    assert nav_pages(nav) == ["index.md", "a.md", "b.md", "c/c.md"]


def test_the_sites_hook_turns_links_outside_docs_into_paths() -> None:
    """On the site (docs/ only) a link to a repository file outside docs/ becomes its path in
    code; links inside docs/, external links, anchors, images and code blocks are kept."""
    sys.path.insert(0, str(ROOT / "tools"))
    from mkdocs_hooks import rewrite

    text = (
        "[`hrl_trpo/config.py`](../hrl_trpo/config.py) [README](../README.md) "
        "[`benchmarks/`](../benchmarks/) [s](sweeps.md#grid) [w](https://x.org/a) [t](#top) "
        "![f](fig3_1_full.png)\n```\n[c](../c.py)\n```\n[d](../d/e.py#L3)"
    )
    assert rewrite(text, "algorithms.md") == (
        "`hrl_trpo/config.py` README (`README.md`) `benchmarks/` [s](sweeps.md#grid) "
        "[w](https://x.org/a) [t](#top) ![f](fig3_1_full.png)\n```\n[c](../c.py)\n```\n"
        "d (`d/e.py`)"
    )
    assert rewrite("[r](../reproduction.md)", "search_tune_wgppi/search.md") == (
        "[r](../reproduction.md)"
    )


@pytest.mark.slow
def test_the_site_builds_with_mkdocs_strict(tmp_path) -> None:
    """``mkdocs build --strict`` (what ``make docs`` and CI run): no warning. Skipped where
    the ``docs`` extra is not installed."""
    pytest.importorskip("mkdocs")
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "api" / "index.html").is_file()
