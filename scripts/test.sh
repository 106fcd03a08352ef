#!/usr/bin/env bash
# The test suite, on a fresh machine: creates/reuses .venv, installs, runs pytest (all tiers).
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$VPY" -m pytest -q -rs "$@"
