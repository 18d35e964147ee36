"""The deformation node's side of tracking/reference (contract): the latched announcements in,
the tracker's reset service out, the decisions of pipeline/tracker_reference.py in between."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from msg_adapters import stamp_ns as stamp_of
from msg_adapters.flavours import rclpy_class
from tadf_ros import contract
from tadf_ros.pipeline.tracker_reference import TrackerReferences
from tadf_ros.ros.inputs import InputSet
from tadf_ros.ros.qos import latched_qos


class TrackerFollower:
    """Created by a node's configure: subscribes to tracking/reference and makes a client of
    the tracker's reset service; ``requeue`` takes back the input sets held until the first
    announcement."""

    def __init__(
        self,
        node: Any,
        hold_limit: int,
        reset_service: str,
        requeue: Callable[[InputSet], None],
    ) -> None:
        from std_srvs.srv import Trigger

        self._node, self._requeue = node, requeue
        self._references = TrackerReferences(hold_limit)
        node.create_subscription(
            rclpy_class('std_msgs/msg/Header'),
            contract.TRACKING_REFERENCE,
            self._announced,
            latched_qos(),
        )
        self._reset = node.create_client(Trigger, reset_service)

    @property
    def latest_ns(self) -> int | None:
        """The last reference the tracker announced."""
        return self._references.latest

    def _announced(self, header: Any) -> None:
        for item in self._references.announce(stamp_of(header)):
            self._requeue(item)

    def hold(self, item: InputSet) -> bool:
        """Hold a set while no tracking/reference has come; True when it was held."""
        held, dropped = self._references.hold(item)
        if dropped:
            self._node.drops.drop(
                'reference_unknown',
                'no tracking/reference received yet (is the tracker running?); the oldest '
                'waiting frame dropped',
            )
        return held

    def reset(self, response: Any) -> Any:
        """~/reset_reference: the tracker's next frame becomes both nodes' reference."""
        response.success = self._ask_tracker('reset requested')
        response.message = (
            "the tracker's next frame becomes both nodes' reference"
            if response.success
            else f"the tracker's reset service {self._reset.srv_name} is not available"
        )
        return response

    def starts_reference(self, stamp_ns: int, own_ns: int | None, reset_requested: bool) -> bool:
        """Whether this frame starts this node's reference (it is the tracker's reference
        frame); InputError while this node has no frame of the reference the frame's
        displacement refers to (the tracker is asked for a new one). ``reset_requested``:
        this node was asked for a new reference (its reset service, or its input stamps jumped
        back), so the tracker's references seen so far no longer count."""
        if reset_requested:
            self._references.restart()
        decision = self._references.decide(stamp_ns, own_ns)
        if decision.ask_tracker_for is not None:
            self._ask_tracker(
                "this node has no frame of the tracker's reference "
                f'({decision.ask_tracker_for / 1e9:.3f} s)'
            )
        if decision.error is not None:
            raise decision.error
        return decision.starts

    def _ask_tracker(self, reason: str) -> bool:
        from std_srvs.srv import Trigger

        logger, service = self._node.get_logger(), self._reset.srv_name
        if not self._reset.service_is_ready():
            logger.warning(
                f"{reason}; the tracker's reset service {service} is not available (reset the "
                'tracker or restart it)'
            )
            return False
        self._reset.call_async(Trigger.Request())
        logger.info(f'{reason}: asked the tracker for a new reference ({service})')
        return True
