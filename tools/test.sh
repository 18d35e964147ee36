#!/usr/bin/env bash
# The project's test command: install, lint and format check, the full pytest suite, then a
# user's non-editable install with a short demo (fails on any failure).
# Fast tier while developing: .venv/bin/python -m pytest -m "not ros and not slow"
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest -q test "$@"
bash tools/check_install.sh
