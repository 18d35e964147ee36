"""`tadf-deformation`: trains TADF while frames stream in and publishes the 3D deformation.

The node holds parameters, topics, services and diagnostics; the work is a DeformationSession.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from tadf_ros import contract
from tadf_ros.errors import ExportError, InputError
from tadf_ros.nodes.deformation_parameters import PARAMETERS, session_config
from tadf_ros.nodes.model_parameters import MODEL_CONFIG_FILE, with_model_file
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.ros.checkpoints import NodeCheckpoints
from tadf_ros.ros.deformation_outputs import mesh_cdr, points_cdr
from tadf_ros.ros.health import ERROR, ERROR_HOLD_S, OK, WARN
from tadf_ros.ros.inputs import InputSet
from tadf_ros.ros.node_main import spin_node
from tadf_ros.ros.parameters import ParameterValues, declare
from tadf_ros.ros.qos import output_qos, overridable
from tadf_ros.ros.stream_node import StreamNode
from tadf_ros.ros.target_topics import TargetTopics
from tadf_ros.ros.tracker_follower import TrackerFollower

TRAINER_START_TIMEOUT_S = 60.0


class DeformationNode(StreamNode):
    PARAMETERS = PARAMETERS
    JOB = 'deformation'

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tadf_deformation', **kwargs)
        self.session: DeformationSession | None = None
        self.checkpoints: NodeCheckpoints | None = None  # from configure to close

    def _declare_parameters(self) -> ParameterValues:
        """model.config_file first: the file's values are the model.* parameters' defaults."""
        first = declare(self, [MODEL_CONFIG_FILE], self.given_parameters)
        rest = [
            spec
            for spec in with_model_file(PARAMETERS, first[MODEL_CONFIG_FILE.name])
            if spec.name != MODEL_CONFIG_FILE.name
        ]
        return ParameterValues({**first, **declare(self, rest, self.given_parameters)})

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
        self.targets = TargetTopics(self, self._reference_frame_id)
        streams = ['image', 'camera_info', 'keypoints'] + (
            ['mask'] if values.inputs.use_mask else []
        )
        streams += (
            ['right_image', 'right_camera_info'] if values.depth_source == 'stereo' else ['depth']
        )
        streams += ['camera_pose'] if values.camera_pose.enabled else []
        self._follower = (
            TrackerFollower(
                self,
                values.worker.queue_size,
                values.reference.tracker_reset_service,
                lambda item: self.worker.put(item),
            )
            if values.reference.follow_tracker
            else None
        )
        self.checkpoints = NodeCheckpoints(self, self.session, values)
        self._start_streams(values, streams)
        for name in ('takeover_agreement_m', 'takeover_image_agreement_px'):
            self.runtime_handlers[f'model.{name}'] = functools.partial(self._set_gate, name)
        model = self.session.config.model.trainer.device if values.model.enabled else None
        self.get_logger().info(
            f'deformation from {self.inputs.topic("keypoints")} with depth from '
            f'{values.depth_source}; model {"on " + model if model else "off"}'
        )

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

    def _reference_frame_id(self) -> str | None:
        reference = self.session.reference
        return reference.frame_id if reference is not None else None

    def _reset(self, request: Any, response: Any) -> Any:
        if self._follower is None:
            return super()._reset(request, response)
        return self._follower.reset(response)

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
        session, follower = self.session, self._follower
        if follower is not None and follower.hold(item):
            return
        try:
            new_reference = self._take_reset_request()
            if follower is not None:
                own = session.reference.stamp_ns if session.reference is not None else None
                new_reference = follower.starts_reference(stamp_ns, own, new_reference)
            estimate = session.step(self._decode(messages), new_reference=new_reference)
        except InputError as error:
            self.drops.drop(error.cause, str(error))
            return
        if estimate.new_reference:
            self.get_logger().info(
                f'new reference at {stamp_ns / 1e9:.3f} s: {estimate.measured_points} of '
                f'{len(estimate.uv)} points have depth'
            )
        with self.publish_time.timing():
            self._publish(estimate, stamp_ns)
        self._export_mesh(estimate)
        self.output_rate.record(time.monotonic() - arrival)
        known = np.isfinite(estimate.delta).all(axis=1)
        self.get_logger().debug(
            f'frame {stamp_ns / 1e9:.3f} s: estimate from {estimate.source}'
            f'{" (model: " + ", ".join(estimate.model_parts) + ")" if estimate.model_parts else ""}'
            f', {int(known.sum())} of {len(known)} points, largest |dx| '
            f'{estimate.max_displacement_m * 1e3:.2f} mm, '
            f'{(time.monotonic() - arrival) * 1e3:.0f} ms after its inputs were complete'
        )

    def _publish(self, estimate: Any, stamp_ns: int) -> None:
        self._points_publisher.publish(
            points_cdr(
                estimate.uv,
                estimate.x_ref,
                estimate.delta,
                estimate.sigma,
                stamp_ns,
                estimate.frame_id,
            )
        )
        self.targets.publish(
            estimate.x_ref + estimate.delta, estimate.new_reference, stamp_ns, estimate.frame_id
        )
        rate = float(self.values.mesh.publish_rate_hz)
        now = time.monotonic()
        if estimate.new_reference or rate <= 0 or now - self._mesh_published_at >= 1 / rate:
            self._mesh_published_at = now
            self._mesh_publisher.publish(
                mesh_cdr(
                    estimate.mesh,
                    estimate.delta,
                    stamp_ns,
                    estimate.frame_id,
                    estimate.camera_motion,
                )
            )

    def _diagnose(self) -> None:
        statistics = self.session.statistics()
        maximum = statistics.max_displacement_m
        alert = float(self.values.alert_displacement_m)
        tracker_ns = self._follower.latest_ns if self._follower is not None else None
        autosave = self.checkpoints.autosave if self.checkpoints is not None else None
        level, message = OK, f'estimate from {statistics.source}'
        failed_at, cause = self._training_error
        if time.monotonic() - failed_at < ERROR_HOLD_S:
            level, message = ERROR, f'training failed ({cause}); estimate from {statistics.source}'
        elif statistics.reference_stamp_ns is None:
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
                **statistics.diagnostic_values(),
                'targets': len(self.targets.targets),
                'ply_export_failures': self.export_failures,
                'autosave_failures': autosave.failures if autosave is not None else 0,
                'tracker_reference_stamp': (
                    f'{tracker_ns / 1e9:.3f}' if tracker_ns is not None else ''
                ),
            },
        )

    def close(self) -> None:
        """Stop the worker and the trainer; the checkpoint is written first where one is
        configured."""
        if self.session is None:
            return super().close()
        checkpoints, self.checkpoints = self.checkpoints, None  # None: configure failed early
        if checkpoints is not None:
            checkpoints.stop_autosave()
        super().close()
        if checkpoints is not None:
            checkpoints.save_at_close()
        self.session.stop_training()
        self.session = None


def main() -> None:
    sys.exit(spin_node(DeformationNode))
