#!/usr/bin/env bash
# The demo, on a fresh machine: creates/reuses .venv, installs, then runs the single-process
# bringup (virtual DCDEA leg + duty-ratio controller, leg_energy_recovery scene, built-in defaults).
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
exec "$ROOT/.venv/bin/dcdea_bringup" "$@"
