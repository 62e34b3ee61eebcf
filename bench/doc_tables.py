"""Generated tables in the docs: the text between ``<!-- TAG:NAME -->`` and ``<!-- /TAG:NAME -->``.

A benchmark writes its figures to JSON and regenerates its document's tables from them, so
the numbers a page shows are the benchmark's, not retyped.
"""

from __future__ import annotations

import re
from pathlib import Path


def write_marked(path: Path, tag: str, tables: dict[str, str]) -> None:
    """Replace each marked block of ``path`` with ``tables[NAME]``; a missing marker is an error."""
    text = path.read_text()
    for name, table in tables.items():
        pattern = re.compile(rf"(<!-- {tag}:{name} -->\n)(?:.*?\n)?(<!-- /{tag}:{name} -->)", re.S)
        if not pattern.search(text):
            raise SystemExit(f"{path}: no <!-- {tag}:{name} --> markers")
        text = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(2), text)
    path.write_text(text)
