"""Read setup.py's executables and extras without running setup() (test helper)."""

import ast
from pathlib import Path

SETUP = Path(__file__).resolve().parents[1] / "setup.py"


def _assign(name):
    tree = ast.parse(SETUP.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return node.value
    raise KeyError(name)


def executables() -> dict:
    return ast.literal_eval(_assign("EXECUTABLES"))


def ros_extra() -> list:
    lines = (SETUP.parent / "requirements-ros.txt").read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]
