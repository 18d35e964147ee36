#!/usr/bin/env bash
# A user's install: `pip install .` (not editable) into a fresh venv outside the checkout, then
# a short tadf-demo run from another folder, with no ROS environment sourced. Fails if the
# installed package cannot find its parameters, launch file or DDS profile.
set -euo pipefail
cd "$(dirname "$0")/.."
source_dir="$PWD"
work="$(mktemp -d /tmp/tadf-install-check.XXXXXX)"
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/venv"
pip=("$work/venv/bin/python" -m pip install --quiet --disable-pip-version-check)
"${pip[@]}" -r requirements.txt 2>&1 | grep -v "^WARNING: Location" || true
"${pip[@]}" "$source_dir" 2>&1 | grep -v "^WARNING: Location" || true
cd "$work"
env -u AMENT_PREFIX_PATH -u PYTHONPATH "$work/venv/bin/python" - <<'PY'
import importlib.metadata as metadata
from pathlib import Path

import tadf_ros
from tadf_ros.cli.commands import CONSOLE_SCRIPTS
from tadf_ros.resources import share_directory
from tadf_ros.ros.dds import PROFILE

assert 'site-packages' in tadf_ros.__file__, tadf_ros.__file__
share = share_directory()
for name in ('package.xml', 'params/tracker.yaml', 'params/deformation.yaml',
             'launch/tadf.launch.py'):
    assert (share / name).is_file(), share / name
assert PROFILE.is_file(), PROFILE
scripts = {e.name: e.value.split(':')[0] for e in metadata.entry_points(group='console_scripts')
           if e.value.startswith('tadf_ros')}
assert scripts == CONSOLE_SCRIPTS, (scripts, CONSOLE_SCRIPTS)
print(f'installed package: {Path(tadf_ros.__file__).parent}, share: {share}')
PY
env -u AMENT_PREFIX_PATH -u PYTHONPATH "$work/venv/bin/tadf-demo" --out "$work/demo" \
  --frames 6 --size 96x80 --train-after 1 --deformation-param model.width:=16 \
  --deformation-param model.rays_per_batch:=128 > "$work/demo.log" 2>&1 \
  || { cat "$work/demo.log"; ls "$work/demo/logs" && tail -n 20 "$work"/demo/logs/*.log; exit 1; }
"$work/venv/bin/python" -c "
import json, sys
summary = json.load(open('$work/demo/report.json'))['summary']
sys.exit(0 if summary['frames_with_points'] == 6 else f'published {summary}')" \
  || { cat "$work/demo.log"; exit 1; }
echo "check_install: pip install . + tadf-demo (6 frames) OK"
