"""The deformation node's parameters: each declared once, with what in the session's
configuration it fills (``session_config``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from tadf_ros.geometry.fit_config import FitConfig
from tadf_ros.geometry.stereo import StereoConfig
from tadf_ros.nodes.model_parameters import MODEL_PARAMETERS, model_file_config, with_model_file
from tadf_ros.nodes.session_filling import SESSION, described_parameters, filling, with_fields
from tadf_ros.pipeline.session_config import SessionConfig
from tadf_ros.ros.inputs import (
    DEPTH_TRANSPORT_PARAMETERS,
    IMAGE_TRANSPORT_PARAMETERS,
    MASK_PARAMETERS,
    SYNC_PARAMETERS,
)
from tadf_ros.ros.parameters import ParameterSpec, ParameterValues
from tadf_ros.ros.qos import QOS_PARAMETERS
from tadf_ros.ros.stream_parameters import AUTOSTART, DIAGNOSTICS_PERIOD
from tadf_ros.ros.worker import BLAS_THREADS, MAX_WAIT

PARAMETERS = [
    filling('points.stride_px', 'points_stride_px'),
    filling('estimator', 'estimator'),
    *described_parameters('fit', FitConfig),
    filling('direct.max_neighbour_difference_m', 'direct_max_neighbour_difference_m'),
    filling('depth.radius_px', ('depth_radius_px', 'fit.depth_radius_px')),
    filling('mesh.stride_px', 'mesh_stride_px'),
    ParameterSpec(
        'mesh.publish_rate_hz',
        2.0,
        'largest rate of deformation/mesh (Hz; 0: every '
        'frame); deformation/points and deformation/targets come every frame',
        0.0,
        1000.0,
        read_only=False,
    ),
    filling('mesh.max_triangles', 'mesh_max_triangles'),
    filling('mesh.sdf_resolution', 'schedule.mesh_resolution'),
    filling('mesh.refresh_iterations', 'schedule.mesh_every'),
    filling('depth_source', 'depth.source'),
    *described_parameters('stereo', StereoConfig, 'depth.stereo'),
    filling('depth.fill_holes_px', 'depth.fill_holes_px'),
    ParameterSpec(
        'camera_pose.enabled',
        False,
        'synchronise with camera/pose (the left camera '
        "optical frame in a fixed frame) and leave the camera's own motion out of the "
        'deformation (outputs stay in the current camera frame)',
    ),
    *MODEL_PARAMETERS,
    ParameterSpec(
        'alert_displacement_m',
        0.005,
        'diagnostics level WARN above this largest displacement (m)',
        0.0,
        1.0,
        read_only=False,
    ),
    ParameterSpec('export.ply_dir', '', 'write each published mesh as PLY here (empty: off)'),
    ParameterSpec(
        'checkpoint.save_path',
        '',
        'checkpoint written on shutdown and by ~/save_checkpoint (empty: none on shutdown)',
    ),
    ParameterSpec(
        'checkpoint.resume_path', '', 'checkpoint to resume from (its reference is kept)'
    ),
    ParameterSpec(
        'checkpoint.autosave_period_s',
        60.0,
        'write checkpoint.save_path this often '
        'while the model trains (s; 0: only on shutdown and ~/save_checkpoint), so that '
        'a killed node loses at most this much training',
        0.0,
        86400.0,
    ),
    ParameterSpec(
        'checkpoint.start_fresh_if_unreadable',
        False,
        'start without the checkpoint '
        'when checkpoint.resume_path cannot be read (false: the node stops with the '
        'reason)',
    ),
    ParameterSpec(
        'reference.follow_tracker',
        True,
        'take the reference the tracker announces on '
        "tracking/reference, and publish a frame only while it is this node's too "
        '(false: the first frame and each reset are the reference)',
    ),
    ParameterSpec(
        'reference.tracker_reset_service',
        'tadf_tracker/reset_reference',
        'the '
        "tracker's reset service: called by this node's ~/reset_reference, and when "
        "this node has no frame of the tracker's reference (it started later)",
    ),
    ParameterSpec(
        'worker.queue_size',
        8,
        'frames waiting for the worker (a new reference takes '
        'it about 0.1 s at 640 x 512); the oldest is dropped (and counted) beyond this',
        1,
        100,
    ),
    MAX_WAIT,
    BLAS_THREADS,
    DIAGNOSTICS_PERIOD,
    *MASK_PARAMETERS,
    *IMAGE_TRANSPORT_PARAMETERS,
    *DEPTH_TRANSPORT_PARAMETERS,
    *QOS_PARAMETERS,
    *SYNC_PARAMETERS,
    AUTOSTART,
]


def session_config(values: ParameterValues) -> SessionConfig:
    """The session's configuration: SESSION, its model from ``model.config_file`` where one is
    given, with every parameter in the field it fills."""
    fields = {target: values[spec.name] for spec in PARAMETERS for target in spec.fills}
    ply_dir = values.export.ply_dir
    base = replace(SESSION, model=model_file_config(values.model.config_file))
    return replace(with_fields(base, fields), ply_dir=Path(ply_dir) if ply_dir else None)


def parameter_values(overrides: dict[str, Any]) -> ParameterValues:
    """The parameters' values as the node declares them: ``overrides`` over the defaults
    (those of the model.* parameters from ``model.config_file`` where it is given)."""
    path = overrides.get('model.config_file', '')
    specs = with_model_file(PARAMETERS, path)
    return ParameterValues({spec.name: overrides.get(spec.name, spec.default) for spec in specs})
