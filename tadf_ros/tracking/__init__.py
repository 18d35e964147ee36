"""Grid key-point tracking and dense displacement fields (ROS-free)."""

from tadf_ros.tracking.backend import TrackerBackend, TrackState
from tadf_ros.tracking.grid import GridSpec, grid_points
from tadf_ros.tracking.grid_tracker import GridTracker, TrackingResult
from tadf_ros.tracking.interpolation import densify, fill_invisible
from tadf_ros.tracking.lucas_kanade import LucasKanadeTracker
from tadf_ros.tracking.lucas_kanade_config import LucasKanadeConfig

__all__ = [
    'GridSpec',
    'GridTracker',
    'LucasKanadeConfig',
    'LucasKanadeTracker',
    'TrackState',
    'TrackerBackend',
    'TrackingResult',
    'densify',
    'fill_invisible',
    'grid_points',
]
