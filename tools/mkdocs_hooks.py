"""mkdocs hook (``hooks:`` in mkdocs.yml): a link from a page of docs/ to a file of the
repository outside docs/ (``[`hrl_trpo/config.py`](../hrl_trpo/config.py)``) resolves on GitHub
and in a checkout, but the site holds docs/ only; on the site it becomes the file's path as
code, so ``mkdocs build --strict`` fails only for links that are broken everywhere.
"""

from __future__ import annotations

import posixpath
import re
from typing import Any

FENCE = re.compile(r"(^(```|~~~).*?^\2[ \t]*$)", re.MULTILINE | re.DOTALL)
LINK = re.compile(r"(?<!!)\[([^\]\n]*)\]\(\s*<?([^)\s>]+)>?\s*\)")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)


def outside_docs(target: str, page: str) -> str | None:
    """The repository path ``target`` names from the page ``page`` (a path inside docs/) when
    it lies outside docs/, else None."""
    if EXTERNAL.match(target) or target.startswith("#"):
        return None
    path = posixpath.normpath(posixpath.join(posixpath.dirname(page), target.split("#")[0]))
    if not path.startswith("../"):
        return None
    return path.removeprefix("../") + ("/" if target.endswith("/") else "")


def rewrite(markdown: str, page: str) -> str:
    """``markdown`` with its links to files outside docs/ as their paths in code (outside code
    blocks)."""

    def link(m: re.Match[str]) -> str:
        path = outside_docs(m.group(2), page)
        if path is None:
            return m.group(0)
        text = m.group(1)
        return text if text.strip("`") == path else f"{text} (`{path}`)"

    parts = FENCE.split(markdown)
    out, i = [], 0
    while i < len(parts):
        out.append(LINK.sub(link, parts[i]))
        if i + 1 < len(parts):
            out.append(parts[i + 1])  # a fenced block, as it is
        i += 3
    return "".join(out)


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    return rewrite(markdown, page.file.src_uri)
