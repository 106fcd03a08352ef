"""Fixtures of the real-DDS tier; the harness itself is ros_harness.py (a unique module name, so
that ``from ros_harness import ...`` never picks up another directory's conftest)."""

from ros_harness import domain_id, graph, launch  # noqa: F401  (pytest fixtures)
