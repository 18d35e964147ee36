#!/usr/bin/env bash
# The project's test command: install, lint, then the full pytest suite (fails on any failure).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest -q test "$@"
