#!/usr/bin/env bash
# The main job on a fresh machine: install, then `tadf-demo` on the generated phantom.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install.sh
.venv/bin/tadf-demo "$@"
