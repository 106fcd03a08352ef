#!/usr/bin/env bash
# The test suite, on a fresh machine: creates/reuses .venv, installs, runs pytest (all tiers; the 25 slowest tests listed at the end).
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VPY" -m pytest -q -rs --durations=25 "$@"
