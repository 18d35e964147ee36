#!/usr/bin/env bash
# The project's test command (what .ci/run runs): install (tools/install.sh), lint (ruff check),
# format check (ruff format --check), types of the ROS-free core (mypy, setup.cfg), the full
# pytest suite (real nodes over DDS, real bags; under 10 minutes on 2 cores), then a user's
# non-editable install with a short demo (tools/check_install.sh). Stops at the first failure.
# Fast tier while developing (under a minute): .venv/bin/python -m pytest -m "not ros and not slow"
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
# three workers (pytest-xdist: the ROS tests wait on processes and DDS much of the time, so a third
# keeps the two cores busy), then alone the tests that assert latency or drops under load
.venv/bin/python -m pytest -q -n 3 -m "not serial" test "$@"
.venv/bin/python -m pytest -q -m serial test "$@"
bash tools/check_install.sh
