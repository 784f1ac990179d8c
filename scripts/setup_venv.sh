#!/usr/bin/env bash
# Create (or update) .venv/ at the repository root with pinned dependencies and the five HA packages.
# Idempotent: a second run only re-checks the pins.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
py="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$py" -m venv .venv
fi
stamp=.venv/.ha-requirements.sha
want="$(sha256sum requirements.txt src/*/setup.py | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    .venv/bin/python -m pip install -q --disable-pip-version-check -U pip "setuptools<80" wheel
    .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt
    .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps \
        -e src/ha_msgs_py -e src/ha_sim_bridge -e src/ha_perception -e src/ha_planner -e src/ha_lab
    echo "$want" > "$stamp"
fi
echo "venv ready: $root/.venv (ha: $root/.venv/bin/ha)"
