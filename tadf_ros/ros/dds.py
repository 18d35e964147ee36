"""The Fast DDS profile every tadf_ros process uses unless the user has one of their own."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

PROFILE = Path(__file__).with_name('fastdds_profile.xml')
VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def project_profile_environment(environment: Mapping[str, str]) -> dict[str, str]:
    """The variables that point Fast DDS at the project's profile (large shared-memory
    segments); none when ``environment`` configures a profile already or TADF_DDS_PROFILE=0."""
    if environment.get('TADF_DDS_PROFILE') == '0':
        return {}
    if any(environment.get(name) for name in VARIABLES):
        return {}
    return {name: str(PROFILE) for name in VARIABLES}


def use_project_profile() -> str:
    """Set the project's profile in this process's environment, before rclpy starts; returns
    one line saying which profile the process uses and how to change that."""
    if os.environ.get('TADF_DDS_PROFILE') == '0':
        return 'DDS profile: the middleware default (TADF_DDS_PROFILE=0)'
    given = next((os.environ[name] for name in VARIABLES if os.environ.get(name)), None)
    if given is not None and Path(given) != PROFILE:
        return f'DDS profile: yours, {given} (FASTDDS_DEFAULT_PROFILES_FILE)'
    os.environ.update(project_profile_environment(os.environ))
    return (
        f"DDS profile: the project's, {PROFILE} (large shared-memory segments; "
        'TADF_DDS_PROFILE=0 turns it off, FASTDDS_DEFAULT_PROFILES_FILE sets your own)'
    )
