#!/usr/bin/env bash
# Set up the venv (if needed) with ha_lab's ray and slurm extras, lint with ruff (ruff.toml), and
# run the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# 0..101 (and 215..232) keep DDS clear of the Linux ephemeral ports
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( RANDOM % 102 ))}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
bash scripts/setup_venv.sh
# the packages' optional engines (extras: ha view's foxglove-sdk, the executors' ray and
# submitit), so that their tests run too
.venv/bin/python -m pip install -q --disable-pip-version-check -r requirements-extras.txt
.venv/bin/ruff check .
exec .venv/bin/python -m pytest tests "$@"
