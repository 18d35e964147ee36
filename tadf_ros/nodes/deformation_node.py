"""`tadf-deformation`: trains TADF while frames stream in and publishes the 3D deformation.

The node holds parameters, topics, services and diagnostics; the work is a DeformationSession.
"""

from __future__ import annotations

import functools
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from msg_adapters import clear_targets_markers, point_stamped_to_array, serialize, target_markers
from msg_adapters import stamp_ns as stamp_of
from tadf_ros import contract
from tadf_ros.errors import CheckpointError, ConfigError, ExportError, InputError, TadfError
from tadf_ros.nodes.deformation_parameters import PARAMETERS, session_config
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.pipeline.targets import Targets
from tadf_ros.pipeline.tracker_reference import TrackerReferences
from tadf_ros.ros.autosave import Autosave
from tadf_ros.ros.deformation_outputs import mesh_cdr, points_cdr
from tadf_ros.ros.health import ERROR, ERROR_HOLD_S, OK, WARN
from tadf_ros.ros.inputs import InputSet
from tadf_ros.ros.node_main import spin_node
from tadf_ros.ros.qos import latched_qos, output_qos, overridable
from tadf_ros.ros.stream_node import StreamNode

TRAINER_START_TIMEOUT_S = 60.0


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
        if not self.session.wait_for_trainer(TRAINER_START_TIMEOUT_S):
            self.get_logger().warning(
                f'the trainer process was not up after '
                f'{TRAINER_START_TIMEOUT_S:.0f} s; going on without '
                'waiting for it'
            )
        from std_srvs.srv import Trigger

        from msg_adapters.flavours import rclpy_class

        self._points_publisher = self.create_lifecycle_publisher(
            rclpy_class('sensor_msgs/msg/PointCloud2'),
            contract.DEFORMATION_POINTS,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        self._mesh_publisher = self.create_lifecycle_publisher(
            rclpy_class('visualization_msgs/msg/Marker'),
            contract.DEFORMATION_MESH,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        self._mesh_published_at = -float('inf')
        self.export_failures = 0
        self.targets = Targets()
        self._targets_publisher = self.create_lifecycle_publisher(
            rclpy_class('visualization_msgs/msg/MarkerArray'),
            contract.DEFORMATION_TARGETS,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        self.create_subscription(
            rclpy_class('geometry_msgs/msg/PointStamped'),
            contract.DEFORMATION_TARGETS_ADD,
            self._add_target,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        self.create_service(Trigger, '~/clear_targets', self._clear_targets)
        streams = ['image', 'camera_info', 'displacement'] + (
            ['mask'] if values['inputs.use_mask'] else []
        )
        streams += (
            ['right_image', 'right_camera_info']
            if values['depth_source'] == 'stereo'
            else ['depth']
        )
        streams += ['camera_pose'] if values['camera_pose.enabled'] else []
        self._follow = bool(values['reference.follow_tracker'])
        self._references = TrackerReferences(values['worker.queue_size'])
        if self._follow:
            self.create_subscription(
                rclpy_class('std_msgs/msg/Header'),
                contract.TRACKING_REFERENCE,
                self._tracker_reference,
                latched_qos(),
            )
            self._tracker_reset = self.create_client(
                Trigger, values['reference.tracker_reset_service']
            )
        if values['checkpoint.resume_path']:
            self._resume(Path(values['checkpoint.resume_path']))
        self._save_lock = threading.Lock()
        self._autosave = (
            Autosave(
                values['checkpoint.autosave_period_s'],
                self.save_checkpoint,
                self._trained_iteration,
                self.get_logger(),
            )
            if values['checkpoint.save_path'] and values['checkpoint.autosave_period_s'] > 0
            else None
        )
        self._start_streams(values, streams)
        for name in ('takeover_agreement_m', 'takeover_image_agreement_px'):
            self.runtime_handlers[f'model.{name}'] = functools.partial(self._set_gate, name)
        self.create_service(Trigger, '~/save_checkpoint', self._save_service)
        model = self.session.config.model.trainer.device if values['model.enabled'] else None
        self.get_logger().info(
            f'deformation from {self.inputs.topic("displacement")} with depth from '
            f'{values["depth_source"]}; model {"on " + model if model else "off"}'
        )

    def _resume(self, path: Path) -> None:
        try:
            iteration = self.session.resume(path)
        except CheckpointError as error:
            if not self.values['checkpoint.start_fresh_if_unreadable']:
                raise
            self.get_logger().error(
                f'{error}; starting fresh (checkpoint.start_fresh_if_unreadable)'
            )
            return
        self.get_logger().info(f'resumed from {path} at iteration {iteration}')

    def _trained_iteration(self) -> int | None:
        """The model's iteration while there is something to save."""
        session = self.session
        if session is None or not session.can_save:
            return None
        return session.background.progress.iteration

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
            self._warn_once(
                'ply_export',
                f'{error} (export.ply_dir; the topics go on, '
                'failures counted as ply_export_failures)',
            )

    def _set_gate(self, name: str, value: float) -> None:
        self.session.config = replace(self.session.config, **{name: float(value)})

    def _add_target(self, message: Any) -> None:
        reference = self.session.reference
        frame_id = message.header.frame_id
        if reference is not None and frame_id and frame_id != reference.frame_id:
            self.drops.drop(
                'target_frame',
                f'target in frame {frame_id!r}; targets must be in '
                f'the camera optical frame {reference.frame_id!r} (in RViz: set the '
                'fixed frame to it)',
            )
            return
        point = point_stamped_to_array(message)
        if not np.isfinite(point).all():
            self.drops.drop('target_invalid', f'target {point.tolist()} is not finite')
            return
        self.targets.add(point, stamp_of(message))
        self.get_logger().info(
            f'target {len(self.targets)} added at {point.round(4).tolist()} '
            f'm ({stamp_of(message) / 1e9:.3f} s)'
        )

    def _clear_targets(self, request: Any, response: Any) -> Any:
        response.success, response.message = True, f'{self.targets.clear()} target(s) removed'
        reference = self.session.reference
        self._targets_publisher.publish(
            serialize(
                clear_targets_markers(
                    stamp_ns=self.get_clock().now().nanoseconds,
                    frame_id=reference.frame_id if reference is not None else '',
                )
            )
        )
        return response

    def _tracker_reference(self, header: Any) -> None:
        for item in self._references.announce(stamp_of(header)):
            self.worker.put(item)

    def _await_reference(self, item: InputSet) -> bool:
        """Hold a set while no tracking/reference has come; True when it was held."""
        held, dropped = self._references.hold(item)
        if dropped:
            self.drops.drop(
                'reference_unknown',
                'no tracking/reference received yet (is the '
                'tracker running?); the oldest waiting frame dropped',
            )
        return held

    def _reset(self, request: Any, response: Any) -> Any:
        if not self._follow:
            return super()._reset(request, response)
        response.success = self._ask_tracker_for_reference('reset requested')
        response.message = (
            "the tracker's next frame becomes both nodes' reference"
            if response.success
            else f"the tracker's reset service {self._tracker_reset.srv_name} is not available"
        )
        return response

    def _ask_tracker_for_reference(self, reason: str) -> bool:
        from std_srvs.srv import Trigger

        service = self._tracker_reset.srv_name
        if not self._tracker_reset.service_is_ready():
            self.get_logger().warning(
                f"{reason}; the tracker's reset service {service} is not "
                'available (reset the tracker or restart it)'
            )
            return False
        self._tracker_reset.call_async(Trigger.Request())
        self.get_logger().info(f'{reason}: asked the tracker for a new reference ({service})')
        return True

    def _follows_tracker(self, stamp_ns: int) -> bool:
        """Whether this frame starts this node's reference (it is the tracker's reference
        frame); InputError while this node has no frame of the reference the frame's
        displacement refers to (the tracker is asked for a new one)."""
        if self._take_reset_request():
            self._references.restart()
        own = self.session.reference
        decision = self._references.decide(stamp_ns, own.stamp_ns if own is not None else None)
        if decision.ask_tracker_for is not None:
            self._ask_tracker_for_reference(
                "this node has no frame of the tracker's reference "
                f'({decision.ask_tracker_for / 1e9:.3f} s)'
            )
        if decision.error is not None:
            raise decision.error
        return decision.starts

    def _training_failed(self, error: Exception) -> None:
        self._training_error = (time.monotonic(), f'{type(error).__name__}: {error}')
        self.get_logger().error(
            f'training failed: {self._training_error[1]}; the direct '
            'estimate until the model, restarted from its last good state, '
            'takes over again'
        )
        self.drops.drop('training_error', str(error))

    def _process(self, item: InputSet) -> None:
        stamp_ns, messages, arrival = item
        session = self.session
        if self._follow and self._await_reference(item):
            return
        try:
            new_reference = (
                self._follows_tracker(stamp_ns) if self._follow else self._take_reset_request()
            )
            frame = session.with_depth(self._decode(messages))
            estimate = session.process(frame, new_reference=new_reference)
        except InputError as error:
            self.drops.drop(error.cause, str(error))
            return
        reference = session.reference
        if estimate.new_reference:
            known = int(np.isfinite(reference.x_ref).all(axis=1).sum())
            self.get_logger().info(
                f'new reference at {stamp_ns / 1e9:.3f} s: {known} of '
                f'{len(reference.uv)} points have depth'
            )
        self._points_publisher.publish(
            points_cdr(
                reference.uv,
                estimate.x_ref,
                estimate.delta,
                estimate.sigma,
                stamp_ns,
                frame.frame_id,
            )
        )
        positions = self.targets.observe(
            stamp_ns, estimate.x_ref + estimate.delta, estimate.new_reference
        )
        self._targets_publisher.publish(
            serialize(target_markers(positions, stamp_ns=stamp_ns, frame_id=frame.frame_id))
        )
        self._export_mesh(estimate)
        rate = float(self.get_parameter('mesh.publish_rate_hz').value)
        now = time.monotonic()
        if estimate.new_reference or rate <= 0 or now - self._mesh_published_at >= 1 / rate:
            self._mesh_published_at = now
            self._mesh_publisher.publish(
                mesh_cdr(
                    reference.published_mesh,
                    estimate.delta,
                    stamp_ns,
                    frame.frame_id,
                    estimate.camera_motion,
                )
            )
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
            level, message = (
                WARN,
                (f'displacement {maximum * 1e3:.1f} mm above the alert of {alert * 1e3:.1f} mm'),
            )
        self._publish_status(
            level,
            message,
            {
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
                'autosave_failures': self._autosave.failures if self._autosave else 0,
                'reference_stamp': f'{reference.stamp_ns / 1e9:.3f}' if reference else '',
                'tracker_reference_stamp': (
                    f'{self._references.latest / 1e9:.3f}'
                    if self._references.latest is not None
                    else ''
                ),
            },
        )

    def close(self) -> None:
        """Stop the worker and the trainer; the checkpoint is written first where one is
        configured."""
        if self.session is None:
            return super().close()
        autosave = getattr(self, '_autosave', None)  # absent where configure failed early
        if autosave is not None:
            autosave.stop()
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
