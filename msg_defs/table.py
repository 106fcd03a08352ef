"""Render the README's interface table from ``msg_defs.interface``.

``python -m msg_defs.table --write README.md`` rewrites the section between the markers;
``tests/test_msg_defs.py`` fails when README.md differs from ``render_interface_table()``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from msg_defs.interface import SERVICES, TOPICS

__all__ = ["START_MARKER", "END_MARKER", "render_interface_table", "readme_section", "replace_section", "main"]

START_MARKER = "<!-- interface-table:start -->"
END_MARKER = "<!-- interface-table:end -->"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_interface_table() -> str:
    lines = [
        "Names are relative: run a device under a namespace with `--ros-args -r __ns:=/leg_left`.",
        "Generated from `msg_defs` (`python -m msg_defs.table --write README.md`); "
        "node parameters are in [docs/ROS_NODES.md](docs/ROS_NODES.md).",
        "",
        "| Topic | Dir | Type | Unit | QoS | Description |",
        "|---|---|---|---|---|---|",
    ]
    for t in TOPICS:
        desc = t.description + (f" Only when: {t.optional}." if t.optional else "")
        lines.append(
            f"| `{t.name}` | {t.direction} | `{t.type_name}` | {_cell(t.unit) or '-'} | "
            f"{t.qos.describe()} | {_cell(desc)} |"
        )
    lines += ["", "| Service | Type | Description |", "|---|---|---|"]
    for s in SERVICES:
        lines.append(f"| `{s.name}` | `{s.type_name}` | {_cell(s.description)} |")
    return "\n".join(lines) + "\n"


def readme_section(readme_text: str) -> str:
    """The text strictly between the markers (ValueError if they are missing or misordered)."""
    start = readme_text.find(START_MARKER)
    end = readme_text.find(END_MARKER)
    if start < 0 or end < 0 or end < start:
        raise ValueError(f"README: markers {START_MARKER} ... {END_MARKER} missing or out of order")
    return readme_text[start + len(START_MARKER):end].strip("\n") + "\n"


def replace_section(readme_text: str) -> str:
    readme_section(readme_text)  # validates the markers
    start = readme_text.find(START_MARKER) + len(START_MARKER)
    end = readme_text.find(END_MARKER)
    return readme_text[:start] + "\n" + render_interface_table() + readme_text[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", metavar="README", help="rewrite the section of this file in place")
    args = ap.parse_args(argv)
    if args.write:
        path = Path(args.write)
        path.write_text(replace_section(path.read_text()))
    else:
        sys.stdout.write(render_interface_table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
