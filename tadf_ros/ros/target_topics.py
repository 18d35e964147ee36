"""The deformation node's targets (contract): points added on deformation/targets/add, followed
on deformation/targets (a MarkerArray), cleared by ~/clear_targets."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from msg_adapters import clear_targets_markers, point_stamped_to_array, serialize, target_markers
from msg_adapters import stamp_ns as stamp_of
from msg_adapters.flavours import rclpy_class
from tadf_ros import contract
from tadf_ros.pipeline.targets import Targets
from tadf_ros.ros.qos import output_qos, overridable


class TargetTopics:
    """Created by a node's configure; ``reference_frame_id`` gives the frame targets must be in
    (None: no reference yet)."""

    def __init__(self, node: Any, reference_frame_id: Callable[[], str | None]) -> None:
        from std_srvs.srv import Trigger

        self._node, self._reference_frame_id = node, reference_frame_id
        self.targets = Targets()
        self._publisher = node.create_lifecycle_publisher(
            rclpy_class('visualization_msgs/msg/MarkerArray'),
            contract.DEFORMATION_TARGETS,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        node.create_subscription(
            rclpy_class('geometry_msgs/msg/PointStamped'),
            contract.DEFORMATION_TARGETS_ADD,
            self._add,
            output_qos(),
            qos_overriding_options=overridable(),
        )
        node.create_service(Trigger, '~/clear_targets', self._clear)

    def publish(
        self, points_m: np.ndarray, new_reference: bool, stamp_ns: int, frame_id: str
    ) -> None:
        """The targets followed to this frame's deformed points ``points_m``."""
        positions = self.targets.observe(stamp_ns, points_m, new_reference)
        self._publisher.publish(
            serialize(target_markers(positions, stamp_ns=stamp_ns, frame_id=frame_id))
        )

    def _add(self, message: Any) -> None:
        node, reference_frame = self._node, self._reference_frame_id()
        frame_id = message.header.frame_id
        if reference_frame is not None and frame_id and frame_id != reference_frame:
            node.drops.drop(
                'target_frame',
                f'target in frame {frame_id!r}; targets must be in the camera optical frame '
                f'{reference_frame!r} (in RViz: set the fixed frame to it)',
            )
            return
        point = point_stamped_to_array(message)
        if not np.isfinite(point).all():
            node.drops.drop('target_invalid', f'target {point.tolist()} is not finite')
            return
        self.targets.add(point, stamp_of(message))
        node.get_logger().info(
            f'target {len(self.targets)} added at {point.round(4).tolist()} m '
            f'({stamp_of(message) / 1e9:.3f} s)'
        )

    def _clear(self, request: Any, response: Any) -> Any:
        response.success, response.message = True, f'{self.targets.clear()} target(s) removed'
        stamp_ns = self._node.get_clock().now().nanoseconds
        frame_id = self._reference_frame_id() or ''
        self._publisher.publish(
            serialize(clear_targets_markers(stamp_ns=stamp_ns, frame_id=frame_id))
        )
        return response
