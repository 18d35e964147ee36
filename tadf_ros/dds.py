"""The Fast DDS profile every tadf_ros process uses unless the user has one of their own."""

from __future__ import annotations

import os
from pathlib import Path

PROFILE = Path(__file__).with_name('fastdds_profile.xml')
VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def use_project_profile() -> None:
    """Point Fast DDS at the project's profile (large shared-memory segments), before rclpy
    starts, unless a profile is already configured or TADF_DDS_PROFILE=0."""
    if os.environ.get('TADF_DDS_PROFILE') == '0':
        return
    if any(os.environ.get(name) for name in VARIABLES):
        return
    for name in VARIABLES:
        os.environ[name] = str(PROFILE)
