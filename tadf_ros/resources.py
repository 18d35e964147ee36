"""Files the package installs beside its code: parameter files, the launch file, the DDS
profile; found whether or not a ROS environment is sourced."""

from __future__ import annotations

import site
import sys
from pathlib import Path

from tadf_ros.errors import ConfigError

PACKAGE = 'tadf_ros'
_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def _ament_share() -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, OSError, ValueError):  # no index, or not in it
        return None


def share_candidates() -> list[Path]:
    """Where share/tadf_ros may be, in the order they are tried: the source checkout, the
    interpreter's prefix (pip and venv installs), the user base, the ament index (colcon)."""
    candidates = [
        _SOURCE_ROOT,
        Path(sys.prefix) / 'share' / PACKAGE,
        Path(site.getuserbase()) / 'share' / PACKAGE,
    ]
    ament = _ament_share()
    if ament is not None:
        candidates.append(ament)
    return candidates


def share_directory() -> Path:
    """The first candidate that holds params/ and package.xml."""
    candidates = share_candidates()
    for candidate in candidates:
        if (candidate / 'params').is_dir() and (candidate / 'package.xml').is_file():
            return candidate
    raise ConfigError(
        'cannot find the installed tadf_ros share folder (params/, package.xml); '
        f'looked in {", ".join(str(c) for c in candidates)}'
    )


def params_directory() -> Path:
    return share_directory() / 'params'
