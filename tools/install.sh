#!/usr/bin/env bash
# Create (or reuse) .venv beside the project and install tadf_ros with its pinned requirements.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt 2>&1 \
  | grep -v "^WARNING: Location" || true
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e . 2>&1 \
  | grep -v "^WARNING: Location" || true
.venv/bin/python -c "import rclpy, rosbags, torch, msg_adapters, tadf_ros, bags" \
  || { echo "install.sh: the environment is incomplete" >&2; exit 1; }
