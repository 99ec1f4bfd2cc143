#!/usr/bin/env python3
"""Rewrite the parameter tables in docs/ from the config dataclasses they describe.

A table sits between `<!-- parameters: module:Class -->` and `<!-- end parameters -->`; this script
replaces what is between them with fdq_core.config_cli.markdown_table(Class). `--check` changes nothing
and exits 1 naming each table that differs (test/project/test_docs_parameters.py runs it).

    python scripts/parameter_tables.py [--check]
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fdq_core.config_cli import markdown_table  # noqa: E402

BLOCK = re.compile(r"(<!-- parameters: (?P<target>[\w.]+:\w+) -->\n)(?P<table>.*?)(<!-- end parameters -->)", re.S)


def render(text: str) -> str:
    """`text` with every marked table regenerated."""

    def table(m: re.Match[str]) -> str:
        module, cls = m["target"].split(":")
        return m.group(1) + markdown_table(getattr(importlib.import_module(module), cls)) + "\n" + m.group(4)

    return BLOCK.sub(table, text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table is out of date")
    args = parser.parse_args(argv)
    stale = []
    for path in sorted((ROOT / "docs").glob("*.md")):
        text = path.read_text()
        new = render(text)
        if new != text:
            stale.append(path.relative_to(ROOT))
            if not args.check:
                path.write_text(new)
    if args.check and stale:
        print(f"parameter tables out of date in {', '.join(map(str, stale))}: run python scripts/parameter_tables.py",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
