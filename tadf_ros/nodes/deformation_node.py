"""`tadf-deformation`: trains TADF while frames stream in and publishes the 3D deformation.

The node holds parameters, topics, services and diagnostics; the work is a DeformationSession.
"""

from __future__ import annotations

import functools
import sys
import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from msg_adapters import clear_targets_markers, point_stamped_to_array, serialize, target_markers
from msg_adapters import stamp_ns as stamp_of
from tadf_ros import contract
from tadf_ros.errors import CheckpointError, ConfigError, ExportError, InputError, TadfError
from tadf_ros.geometry.depth_fill import DEFAULT_MAX_HOLE_PX, LARGEST_MAX_HOLE_PX
from tadf_ros.geometry.depth_smoothing import DEFAULT_DEPTH_RADIUS_PX, MAX_DEPTH_RADIUS_PX
from tadf_ros.geometry.frame_fit import FitConfig
from tadf_ros.geometry.stereo import StereoConfig
from tadf_ros.model import TADFConfig
from tadf_ros.model.background import BackgroundSchedule
from tadf_ros.pipeline.session import DeformationSession, SessionConfig
from tadf_ros.pipeline.targets import Targets
from tadf_ros.ros.deformation_outputs import mesh_cdr, points_cdr
from tadf_ros.ros.health import ERROR, ERROR_HOLD_S, OK, WARN
from tadf_ros.ros.inputs import (
    DEPTH_TRANSPORT_PARAMETERS,
    IMAGE_TRANSPORT_PARAMETERS,
    MASK_PARAMETERS,
    SYNC_PARAMETERS,
)
from tadf_ros.ros.node_main import spin_node
from tadf_ros.ros.parameters import ParameterSpec
from tadf_ros.ros.qos import QOS_PARAMETERS, latched_qos, output_qos
from tadf_ros.ros.stream_node import AUTOSTART, StreamNode
from tadf_ros.ros.worker import BLAS_THREADS

FIT = FitConfig()
PARAMETERS = [
    ParameterSpec('points.stride_px', 8, 'spacing of the sampled reference points (px)', 1, 64),
    ParameterSpec('estimator', 'fit', 'the live estimate: each frame fitted to its tracks and '
                  'depth (fit), or tracked pixels back-projected with their depth (direct)',
                  choices=('fit', 'direct')),
    ParameterSpec('fit.node_columns', FIT.node_columns, 'control-grid nodes of the fit across '
                  'the image width (the rows follow at the same spacing)', 2, 200),
    ParameterSpec('fit.track_px', FIT.track_px, 'expected error of a good track (px): tracks '
                  'far beyond it lose their weight', 0.01, 100.0),
    ParameterSpec('fit.depth_m', FIT.depth_m, 'expected error of a good depth sample (m)',
                  1e-6, 0.1),
    ParameterSpec('fit.smoothness_m', FIT.smoothness_m, 'expected displacement difference '
                  'between neighbouring nodes (m)', 1e-6, 0.1),
    ParameterSpec('fit.temporal_m', FIT.temporal_m, 'expected change of a node\'s '
                  'displacement between frames (m)', 1e-6, 1.0),
    ParameterSpec('fit.iterations', FIT.iterations, 'reweighting passes of the fit per frame',
                  1, 20),
    ParameterSpec('direct.max_neighbour_difference_m', 0.003, 'the direct estimate of a point '
                  'is refused (NaN) where it differs from the median of its 8 nearest '
                  "neighbours' by more than this (m; 0: never): a point tracked or depth-sampled "
                  'across an edge jumps alone', 0.0, 1.0),
    ParameterSpec('direct.depth_radius_px', DEFAULT_DEPTH_RADIUS_PX, 'the reference points, '
                  'the direct estimate and the fit\'s depth samples take the robust mean of the '
                  'depths within this of their pixel (px; 0: the pixel\'s own)', 0,
                  MAX_DEPTH_RADIUS_PX),
    ParameterSpec('mesh.stride_px', 4, 'spacing of the depth-map mesh vertices (px)', 1, 64),
    ParameterSpec('mesh.publish_rate_hz', 2.0, 'largest rate of deformation/mesh (Hz; 0: every '
                  'frame); deformation/points and deformation/targets come every frame', 0.0,
                  1000.0, read_only=False),
    ParameterSpec('mesh.max_triangles', 20000, 'triangles of deformation/mesh at most (vertex '
                  'clustering beyond; the PLY export keeps the full mesh); about 120 bytes each',
                  100, 10000000),
    ParameterSpec('mesh.sdf_resolution', 64, 'marching-cubes grid of the SDF mesh', 16, 256),
    ParameterSpec('mesh.refresh_iterations', 500, 'training iterations between SDF meshes; '
                  'one replaces the depth-map mesh once the model is trusted (0: never)', 0,
                  1000000),
    ParameterSpec('depth_source', 'topic', 'depth from depth/image, or from the stereo pair '
                  '(semi-global matching; baseline from right/camera_info)',
                  choices=('topic', 'stereo')),
    ParameterSpec('stereo.num_disparities', 64, 'SGBM disparity range (multiple of 16)', 16,
                  512),
    ParameterSpec('stereo.block_size', 5, 'SGBM block size (odd)', 1, 31),
    ParameterSpec('depth.fill_holes_px', DEFAULT_MAX_HOLE_PX, 'holes in the depth (highlights, '
                  'stereo mismatches) whose every pixel lies within this of valid depth are '
                  'filled from their rim; wider regions stay invalid (px; 0: none)', 0.0,
                  LARGEST_MAX_HOLE_PX),
    ParameterSpec('camera_pose.enabled', False, 'synchronise with camera/pose (the left camera '
                  'optical frame in a fixed frame) and leave the camera\'s own motion out of the '
                  'deformation (outputs stay in the current camera frame)'),
    ParameterSpec('model.enabled', True, 'train the TADF model (false: the live estimate only)'),
    ParameterSpec('model.use_tracks', True, 'feed P̂_t to the deformation field (false: the '
                  'EndoSurf baseline)'),
    ParameterSpec('model.device', 'auto', 'torch device', choices=('auto', 'cpu', 'cuda')),
    ParameterSpec('model.config_file', '', 'model configuration YAML (empty: defaults)'),
    ParameterSpec('model.track_loss_weight', 3.0, 'weight of the loss that ties the '
                  'deformation field to back-projected tracked points (not in the paper; 0: '
                  'off)', 0.0, 1000.0),
    ParameterSpec('model.samples_near_surface', 8, 'samples per ray in the band around the '
                  'measured depth (the offline configuration has 16)', 1, 256),
    ParameterSpec('model.samples_uniform', 4, 'samples per ray spread between near and far (the '
                  'offline configuration has 8)', 0, 256),
    ParameterSpec('model.width', 64, 'width of the field MLPs', 8, 1024),
    ParameterSpec('model.rays_per_batch', 1024, 'rays per training iteration', 64, 65536),
    ParameterSpec('model.iterations_per_frame', 0, 'training iterations allowed per received '
                  'frame (0: train continuously)', 0, 100000),
    ParameterSpec('model.buffer_frames', 200, 'frames kept for training (reference always '
                  'kept; older frames replaced at random)', 2, 100000),
    ParameterSpec('model.takeover_iterations', 100, 'iterations after which the model may '
                  'replace the live estimate', 1, 10000000),
    ParameterSpec('model.takeover_agreement_m', 0.001, 'the model takes over only while its '
                  'median difference from the live estimate is below this (m; it hands back '
                  'above twice this)', 0.0, 1.0, read_only=False),
    ParameterSpec('model.takeover_image_agreement_px', 0.6, 'and only while its points lie '
                  'within this of the tracked pixels, median over the window and in the frame '
                  '(px; 0: not checked; it hands back above 1.5 x this)', 0.0, 1000.0,
                  read_only=False),
    ParameterSpec('model.takeover_window_frames', 15, 'frames over which the image distance of '
                  'model.takeover_image_agreement_px is taken', 1, 10000),
    ParameterSpec('model.fill_without_depth', True, 'once the model is in use, also estimate '
                  'reference points without measured depth (x_ref where the pixel ray meets the '
                  'model surface; not those on an excluded pixel of the reference frame)'),
    ParameterSpec('model.training_process', True, 'train in a child process of its own, one for '
                  'the node\'s life (false: a thread of the node, which shares the interpreter '
                  'lock with its work)'),
    ParameterSpec('model.torch_threads', 1, 'CPU threads for training (0: torch default)', 0,
                  256),
    ParameterSpec('model.training_nice', 10, 'niceness of the training thread or process '
                  '(0..19), so that inputs and outputs go first on a busy CPU', 0, 19),
    ParameterSpec('model.training_idle_policy', True, 'run the trainer process under Linux\'s '
                  'SCHED_IDLE policy: it trains only on CPU time the nodes leave (false: by its '
                  'niceness alone)'),
    ParameterSpec('model.seed', 0, 'seed of the model and its sampling', 0, 2**31 - 1),
    ParameterSpec('alert_displacement_m', 0.005, 'diagnostics level WARN above this largest '
                  'displacement (m)', 0.0, 1.0, read_only=False),
    ParameterSpec('export.ply_dir', '', 'write each published mesh as PLY here (empty: off)'),
    ParameterSpec('checkpoint.save_path', '', 'checkpoint written on shutdown and by '
                  '~/save_checkpoint (empty: none on shutdown)'),
    ParameterSpec('checkpoint.resume_path', '', 'checkpoint to resume from (its reference is '
                  'kept)'),
    ParameterSpec('checkpoint.autosave_period_s', 60.0, 'write checkpoint.save_path this often '
                  'while the model trains (s; 0: only on shutdown and ~/save_checkpoint), so that '
                  'a killed node loses at most this much training', 0.0, 86400.0),
    ParameterSpec('checkpoint.start_fresh_if_unreadable', False, 'start without the checkpoint '
                  'when checkpoint.resume_path cannot be read (false: the node stops with the '
                  'reason)'),
    ParameterSpec('reference.follow_tracker', True, 'take the reference the tracker announces on '
                  'tracking/reference, and publish a frame only while it is this node\'s too '
                  '(false: the first frame and each reset are the reference)'),
    ParameterSpec('reference.tracker_reset_service', 'tadf_tracker/reset_reference', 'the '
                  'tracker\'s reset service: called by this node\'s ~/reset_reference, and when '
                  'this node has no frame of the tracker\'s reference (it started later)'),
    ParameterSpec('worker.queue_size', 8, 'frames waiting for the worker (a new reference takes '
                  'it about 0.1 s at 640 x 512); the oldest is dropped (and counted) beyond this',
                  1, 100),
    BLAS_THREADS,
    ParameterSpec('diagnostics_period_s', 1.0, 'period of /diagnostics (s)', 0.1, 60.0),
    *MASK_PARAMETERS,
    *IMAGE_TRANSPORT_PARAMETERS,
    *DEPTH_TRANSPORT_PARAMETERS,
    *QOS_PARAMETERS,
    *SYNC_PARAMETERS,
    AUTOSTART,
]


def model_config(values: dict[str, Any]) -> TADFConfig:
    """The model configuration file (or the defaults) with the node's model.* parameters."""
    path = values['model.config_file']
    config = TADFConfig.from_yaml(path) if path else TADFConfig()
    config.deformation.use_tracks = bool(values['model.use_tracks'])
    config.loss.track = float(values['model.track_loss_weight'])
    config.renderer.samples_near_surface = int(values['model.samples_near_surface'])
    config.renderer.samples_uniform = int(values['model.samples_uniform'])
    for field_config in (config.deformation, config.sdf, config.radiance):
        field_config.width = int(values['model.width'])
    config.trainer.device = values['model.device']
    config.trainer.rays_per_batch = int(values['model.rays_per_batch'])
    config.trainer.max_frames = int(values['model.buffer_frames'])
    config.trainer.seed = int(values['model.seed'])
    return config


def session_config(values: dict[str, Any]) -> SessionConfig:
    schedule = BackgroundSchedule(iterations_per_frame=values['model.iterations_per_frame'],
                                  takeover_iterations=values['model.takeover_iterations'],
                                  mesh_every=values['mesh.refresh_iterations'],
                                  mesh_resolution=values['mesh.sdf_resolution'],
                                  nice=values['model.training_nice'],
                                  idle_policy=values['model.training_idle_policy'],
                                  torch_threads=values['model.torch_threads'])
    fit = FitConfig(node_columns=values['fit.node_columns'],
                    track_px=values['fit.track_px'], depth_m=values['fit.depth_m'],
                    smoothness_m=values['fit.smoothness_m'],
                    temporal_m=values['fit.temporal_m'], iterations=values['fit.iterations'],
                    depth_radius_px=values['direct.depth_radius_px'])
    return SessionConfig(
        points_stride_px=values['points.stride_px'], estimator=values['estimator'], fit=fit,
        mesh_stride_px=values['mesh.stride_px'],
        mesh_max_triangles=values['mesh.max_triangles'],
        depth_source=values['depth_source'],
        stereo=StereoConfig(values['stereo.num_disparities'], values['stereo.block_size']),
        depth_fill_holes_px=values['depth.fill_holes_px'],
        model_enabled=values['model.enabled'], model=model_config(values), schedule=schedule,
        takeover_agreement_m=values['model.takeover_agreement_m'],
        takeover_image_agreement_px=values['model.takeover_image_agreement_px'],
        takeover_window_frames=values['model.takeover_window_frames'],
        fill_without_depth=values['model.fill_without_depth'],
        direct_max_neighbour_difference_m=values['direct.max_neighbour_difference_m'],
        direct_depth_radius_px=values['direct.depth_radius_px'],
        training_process=values['model.training_process'],
        ply_dir=Path(values['export.ply_dir']) if values['export.ply_dir'] else None)


class DeformationNode(StreamNode):
    PARAMETERS = PARAMETERS
    JOB = 'deformation'

    def __init__(self, **kwargs: Any) -> None:
        self.session: DeformationSession | None = None
        super().__init__('tadf_deformation', **kwargs)

    def _configure(self) -> None:
        values = self.values
        self._training_error: tuple[float, str] = (-float('inf'), '')
        self.session = DeformationSession(session_config(values), self._training_failed)
        from std_srvs.srv import Trigger

        from msg_adapters.flavours import rclpy_class

        self._points_publisher = self.create_lifecycle_publisher(
            rclpy_class('sensor_msgs/msg/PointCloud2'), contract.DEFORMATION_POINTS,
            output_qos())
        self._mesh_publisher = self.create_lifecycle_publisher(
            rclpy_class('visualization_msgs/msg/Marker'), contract.DEFORMATION_MESH,
            output_qos())
        self._mesh_published_at = -float('inf')
        self.export_failures = 0
        self.targets = Targets()
        self._targets_publisher = self.create_lifecycle_publisher(
            rclpy_class('visualization_msgs/msg/MarkerArray'), contract.DEFORMATION_TARGETS,
            output_qos())
        self.create_subscription(rclpy_class('geometry_msgs/msg/PointStamped'),
                                 contract.DEFORMATION_TARGETS_ADD, self._add_target,
                                 output_qos())
        self.create_service(Trigger, '~/clear_targets', self._clear_targets)
        streams = ['image', 'camera_info', 'displacement'] + (
            ['mask'] if values['inputs.use_mask'] else [])
        streams += (['right_image', 'right_camera_info'] if values['depth_source'] == 'stereo'
                    else ['depth'])
        streams += ['camera_pose'] if values['camera_pose.enabled'] else []
        self._follow = bool(values['reference.follow_tracker'])
        self._tracker_references: deque[int] = deque(maxlen=16)
        # sets that came before the first tracking/reference (its latched sample can arrive a
        # moment after the inputs match), processed once it is there
        self._awaiting_reference: deque[tuple[int, dict, float]] = deque()
        self._reference_lock = threading.Lock()
        self._reset_asked_for: int | None = None
        self._restart_pending = False  # stamps jumped back since this node's reference began
        if self._follow:
            self.create_subscription(rclpy_class('std_msgs/msg/Header'),
                                     contract.TRACKING_REFERENCE, self._tracker_reference,
                                     latched_qos())
            self._tracker_reset = self.create_client(
                Trigger, values['reference.tracker_reset_service'])
        if values['checkpoint.resume_path']:
            self._resume(Path(values['checkpoint.resume_path']))
        self._stop_autosave = threading.Event()
        self.autosave_failures = 0
        self._save_lock = threading.Lock()
        if values['checkpoint.save_path'] and values['checkpoint.autosave_period_s'] > 0:
            threading.Thread(target=self._autosave, args=(values['checkpoint.autosave_period_s'],),
                             name='checkpoint_autosave', daemon=True).start()
        self._start_streams(values, streams)
        for name in ('takeover_agreement_m', 'takeover_image_agreement_px'):
            self.runtime_handlers[f'model.{name}'] = functools.partial(self._set_gate, name)
        self.create_service(Trigger, '~/save_checkpoint', self._save_service)
        model = self.session.config.model.trainer.device if values['model.enabled'] else None
        self.get_logger().info(
            f'deformation from {self.inputs.topic("displacement")} with depth from '
            f'{values["depth_source"]}; model {"on " + model if model else "off"}')

    def _resume(self, path: Path) -> None:
        try:
            iteration = self.session.resume(path)
        except CheckpointError as error:
            if not self.values['checkpoint.start_fresh_if_unreadable']:
                raise
            self.get_logger().error(f'{error}; starting fresh '
                                    '(checkpoint.start_fresh_if_unreadable)')
            return
        self.get_logger().info(f'resumed from {path} at iteration {iteration}')

    def _autosave(self, period_s: float) -> None:
        """Save the checkpoint every period while the model has trained since the last one;
        a failure is logged (one line) and the node goes on."""
        saved_iteration, last_error = -1, ''
        while not self._stop_autosave.wait(period_s):
            background = self.session.background
            if not self.session.can_save or background.progress.iteration == saved_iteration:
                continue
            try:
                saved_iteration = background.progress.iteration
                self.save_checkpoint()
            except TadfError as error:
                self.autosave_failures += 1
                if str(error) != last_error:  # once per cause; all counted in diagnostics
                    self.get_logger().error(f'autosave failed: {error} (counted as '
                                            'autosave_failures; the node goes on)')
                last_error = str(error)

    def save_checkpoint(self) -> str:
        path = self.values['checkpoint.save_path']
        if not path:
            raise ConfigError('checkpoint.save_path is not set')
        with self._save_lock:  # the autosave, the service and the shutdown write one file
            return str(self.session.save_checkpoint(Path(path)))

    # callbacks ---------------------------------------------------------------------------
    def _save_service(self, request: Any, response: Any) -> Any:
        try:
            response.message = f'saved {self.save_checkpoint()}'
            response.success = True
        except TadfError as error:
            response.success, response.message = False, str(error)
        return response

    def _export_mesh(self, estimate: Any) -> None:
        try:
            self.session.export_mesh(estimate)
        except ExportError as error:
            self.export_failures += 1
            self._warn_once('ply_export', f'{error} (export.ply_dir; the topics go on, '
                            'failures counted as ply_export_failures)')

    def _set_gate(self, name: str, value: float) -> None:
        self.session.config = replace(self.session.config, **{name: float(value)})

    def _add_target(self, message: Any) -> None:
        reference = self.session.reference
        frame_id = message.header.frame_id
        if reference is not None and frame_id and frame_id != reference.frame_id:
            self.drops.drop('target_frame', f'target in frame {frame_id!r}; targets must be in '
                            f'the camera optical frame {reference.frame_id!r} (in RViz: set the '
                            'fixed frame to it)')
            return
        point = point_stamped_to_array(message)
        if not np.isfinite(point).all():
            self.drops.drop('target_invalid', f'target {point.tolist()} is not finite')
            return
        self.targets.add(point, stamp_of(message))
        self.get_logger().info(f'target {len(self.targets)} added at {point.round(4).tolist()} '
                               f'm ({stamp_of(message) / 1e9:.3f} s)')

    def _clear_targets(self, request: Any, response: Any) -> Any:
        response.success, response.message = True, f'{self.targets.clear()} target(s) removed'
        reference = self.session.reference
        self._targets_publisher.publish(serialize(clear_targets_markers(
            stamp_ns=self.get_clock().now().nanoseconds,
            frame_id=reference.frame_id if reference is not None else '')))
        return response

    def _tracker_reference(self, header: Any) -> None:
        with self._reference_lock:
            self._tracker_references.append(stamp_of(header))
            waiting = list(self._awaiting_reference)
            self._awaiting_reference.clear()
        for item in waiting:
            self.worker.put(item)

    def _await_reference(self, item: tuple[int, dict, float]) -> bool:
        """Hold a set while no tracking/reference has come (bounded by worker.queue_size);
        True when it was held."""
        with self._reference_lock:
            if self._tracker_references:
                return False
            if len(self._awaiting_reference) == self.values['worker.queue_size']:
                self._awaiting_reference.popleft()
                self.drops.drop('reference_unknown', 'no tracking/reference received yet (is the '
                                'tracker running?); the oldest waiting frame dropped')
            self._awaiting_reference.append(item)
            return True

    def _reset(self, request: Any, response: Any) -> Any:
        if not self._follow:
            return super()._reset(request, response)
        response.success = self._ask_tracker_for_reference('reset requested')
        response.message = ("the tracker's next frame becomes both nodes' reference"
                            if response.success else
                            f'the tracker\'s reset service {self._tracker_reset.srv_name} is '
                            'not available')
        return response

    def _ask_tracker_for_reference(self, reason: str) -> bool:
        from std_srvs.srv import Trigger

        service = self._tracker_reset.srv_name
        if not self._tracker_reset.service_is_ready():
            self.get_logger().warning(f'{reason}; the tracker\'s reset service {service} is not '
                                      'available (reset the tracker or restart it)')
            return False
        self._tracker_reset.call_async(Trigger.Request())
        self.get_logger().info(f'{reason}: asked the tracker for a new reference ({service})')
        return True

    def _follows_tracker(self, stamp_ns: int) -> bool:
        """Whether this frame starts this node's reference (it is the tracker's reference
        frame); InputError while this node's reference is not the one the frame's displacement
        refers to (the latest tracker reference with a stamp not after the frame's)."""
        if self._take_reset_request():
            # a jump back in time: this node's reference starts again at the tracker's next
            # one, even when that has the stamp of the current one (a bag played again)
            self._restart_pending = True
        tracker = next((r for r in reversed(self._tracker_references) if r <= stamp_ns), None)
        if tracker is None:
            raise InputError('reference_unknown', 'the frame is older than every '
                             'tracking/reference received')
        own = self.session.reference
        if own is not None and own.stamp_ns == tracker and not self._restart_pending:
            return False
        if tracker == stamp_ns:
            self._restart_pending = False
            return True
        if self._reset_asked_for != tracker:
            self._reset_asked_for = tracker
            self._ask_tracker_for_reference(
                f'this node has no frame of the tracker\'s reference ({tracker / 1e9:.3f} s)')
        raise InputError('reference_mismatch', f'the displacement refers to the tracker\'s '
                         f'reference at {tracker / 1e9:.3f} s, of which this node has no frame')

    def _training_failed(self, error: Exception) -> None:
        self._training_error = (time.monotonic(), f'{type(error).__name__}: {error}')
        self.get_logger().error(f'training failed: {self._training_error[1]}; the direct '
                                'estimate until the model, restarted from its last good state, '
                                'takes over again')
        self.drops.drop('training_error', str(error))

    def _process(self, item: tuple[int, dict, float]) -> None:
        stamp_ns, messages, arrival = item
        session = self.session
        if self._follow and self._await_reference(item):
            return
        try:
            new_reference = (self._follows_tracker(stamp_ns) if self._follow
                             else self._take_reset_request())
            frame = session.with_depth(self._decode(messages))
            estimate = session.process(frame, new_reference=new_reference)
        except InputError as error:
            self.drops.drop(error.cause, str(error))
            return
        reference = session.reference
        if estimate.new_reference:
            known = int(np.isfinite(reference.x_ref).all(axis=1).sum())
            self.get_logger().info(f'new reference at {stamp_ns / 1e9:.3f} s: {known} of '
                                   f'{len(reference.uv)} points have depth')
        self._points_publisher.publish(points_cdr(reference.uv, estimate.x_ref, estimate.delta,
                                                  estimate.sigma, stamp_ns, frame.frame_id))
        positions = self.targets.observe(stamp_ns, estimate.x_ref + estimate.delta,
                                         estimate.new_reference)
        self._targets_publisher.publish(serialize(target_markers(
            positions, stamp_ns=stamp_ns, frame_id=frame.frame_id)))
        self._export_mesh(estimate)
        rate = float(self.get_parameter('mesh.publish_rate_hz').value)
        now = time.monotonic()
        if estimate.new_reference or rate <= 0 or now - self._mesh_published_at >= 1 / rate:
            self._mesh_published_at = now
            self._mesh_publisher.publish(mesh_cdr(reference.published_mesh, estimate.delta,
                                                  stamp_ns, frame.frame_id,
                                                  estimate.camera_motion))
        self.output_rate.record(time.monotonic() - arrival)

    def _diagnose(self) -> None:
        statistics = self.session.statistics()
        maximum = statistics.max_displacement_m
        alert = float(self.get_parameter('alert_displacement_m').value)
        # the worker replaces the reference meanwhile, and sets its mesh after it
        reference = self.session.reference
        mesh = reference.published_mesh if reference is not None else None
        level, message = OK, f'estimate from {statistics.source}'
        failed_at, cause = self._training_error
        if time.monotonic() - failed_at < ERROR_HOLD_S:
            level, message = ERROR, f'training failed ({cause}); estimate from {statistics.source}'
        elif reference is None:
            level, message = WARN, 'waiting for synchronised input'
        elif alert > 0 and maximum > alert:
            level, message = WARN, (f'displacement {maximum * 1e3:.1f} mm above the alert of '
                                    f'{alert * 1e3:.1f} mm')
        self._publish_status(level, message, {
            'estimate_source': statistics.source,
            'model_parts': statistics.model_parts,
            'model_surface_since_stamp': _stamp_text(statistics.model_surface_since_ns),
            'model_deformation_since_stamp': _stamp_text(statistics.model_deformation_since_ns),
            'frames_without_depth': self.session.frames_without_depth,
            'max_displacement_mm': f'{maximum * 1e3:.2f}',
            'model_direct_difference_mm': f'{statistics.model_direct_difference_m * 1e3:.2f}',
            'model_track_difference_px': f'{statistics.model_track_difference_px:.2f}',
            'model_iterations': statistics.model_iterations,
            'training_iterations_per_s': f'{statistics.iterations_per_second:.2f}',
            'loss': f'{statistics.loss:.5f}',
            'buffer_fill': statistics.buffer_fill,
            'mesh_source': statistics.mesh_source,
            'mesh_triangles': len(mesh.faces) if mesh is not None else 0,
            'targets': len(self.targets),
            'ply_export_failures': self.export_failures,
            'autosave_failures': self.autosave_failures,
            'reference_stamp': f'{reference.stamp_ns / 1e9:.3f}' if reference else '',
            'tracker_reference_stamp': (f'{self._tracker_references[-1] / 1e9:.3f}'
                                        if self._tracker_references else '')})

    def close(self) -> None:
        """Stop the worker and the trainer; the checkpoint is written first where one is
        configured."""
        if self.session is None:
            return super().close()
        self._stop_autosave.set()
        super().close()
        if self.values['checkpoint.save_path'] and self.session.can_save:
            try:
                self.get_logger().info(f'saved {self.save_checkpoint()}')
            except TadfError as error:
                self.get_logger().error(f'checkpoint not saved: {error}')
        self.session.stop_training()
        self.session = None


def _stamp_text(stamp_ns: int | None) -> str:
    return '' if stamp_ns is None else f'{stamp_ns / 1e9:.9f}'


def main() -> None:
    sys.exit(spin_node(DeformationNode))


if __name__ == '__main__':
    main()
