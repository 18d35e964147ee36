"""Subscriptions to the contract's input topics, synchronised by stamp into decoded frames."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

from msg_adapters import deserialize, stamp_ns
from msg_adapters.flavours import rclpy_class
from tadf_ros.contract import TRANSPORT_PARAMETER, TRANSPORTS, stream_topic
from tadf_ros.pipeline.sync import ApproximateTimeSync
from tadf_ros.ros.health import DropCounter, LossMeter, RateMeter
from tadf_ros.ros.parameters import ParameterSpec, ParameterValues
from tadf_ros.ros.qos import latched_qos, overridable
from tadf_ros.tracking.instruments import DETECTION_MODES

SYNC_PARAMETERS = [
    ParameterSpec(
        'sync.queue_size', 10, 'messages kept per input stream while waiting for a match', 1, 1000
    ),
    ParameterSpec(
        'sync.slop_s', 0.01, 'largest stamp difference (s) within a synchronised set', 0.0, 1.0
    ),
    ParameterSpec(
        'sync.warn_after_s',
        3.0,
        'warn when inputs arrive but nothing has synchronised for this long (s)',
        0.5,
        600.0,
    ),
]

MASK_PARAMETERS = [
    ParameterSpec(
        'inputs.use_mask',
        True,
        'synchronise with mask/image and exclude its pixels (tools) from tracking and deformation',
    ),
    ParameterSpec(
        'inputs.instrument_detection',
        'when_no_mask',
        'find instruments and specular '
        'highlights by their low saturation and exclude them too: never, when_no_mask '
        '(inputs.use_mask false) or always',
        choices=DETECTION_MODES,
    ),
    ParameterSpec(
        'inputs.rectify',
        True,
        'rectify images whose camera_info says they are raw (non-zero D, R not the '
        'identity, K other than P) from its K, D, R and P as image_proc does, with their mask '
        'and depth; false uses every image as rectified',
    ),
    ParameterSpec(
        'instruments.max_saturation',
        0.27,
        'HSV saturation below which a pixel counts as instrument or highlight',
        0.01,
        0.99,
        read_only=False,
    ),
]


IMAGE_TRANSPORT_PARAMETERS = [
    ParameterSpec(
        'transport.image',
        'raw',
        'image_transport of the left and right images: raw '
        '(left/image_rect) or compressed (left/image_rect/compressed, jpeg or png)',
        choices=TRANSPORTS['transport.image'],
    ),
    ParameterSpec(
        'transport.mask',
        'raw',
        'image_transport of the mask: raw (mask/image) or '
        'compressed (mask/image/compressed; png keeps it exact, jpeg is thresholded '
        'at 128)',
        choices=TRANSPORTS['transport.mask'],
    ),
]

DEPTH_TRANSPORT_PARAMETERS = [
    ParameterSpec(
        'transport.depth',
        'raw',
        'image_transport of the depth: raw (depth/image) or '
        'compressedDepth (depth/image/compressedDepth, 16UC1 or 32FC1 in PNG)',
        choices=TRANSPORTS['transport.depth'],
    ),
]


def input_topic(stream: str, values: dict[str, Any]) -> tuple[str, str]:
    """(topic, message type) of an input stream under the node's transport.* parameters."""
    return stream_topic(stream, values.get(TRANSPORT_PARAMETER.get(stream, ''), 'raw'))


class InputSet(NamedTuple):
    """One synchronised set of input messages, as it goes to a node's worker."""

    stamp_ns: int
    messages: dict[str, Any]  # stream name -> message
    arrival: float  # time.monotonic() when the set was complete


# Streams used as last received rather than matched by stamp: drivers latch camera_info or
# stamp it their own way (contract, input rules).
LATEST_STREAMS = ('camera_info', 'right_camera_info')
TWIN_CHECK_PERIOD_S = 0.2  # how often the publishers of a latest-received stream are looked at


def _copy(qos: Any) -> Any:
    from rclpy.qos import QoSProfile

    return QoSProfile(
        history=qos.history, depth=qos.depth, reliability=qos.reliability, durability=qos.durability
    )


class SynchronisedInputs:
    """Raw (CDR) subscriptions to ``streams``; each set matched by stamp, with the latest
    message of each LATEST_STREAMS stream added, goes to ``on_set``."""

    def __init__(
        self,
        node: Any,
        streams: list[str],
        qos: Any,
        values: ParameterValues,
        on_set: Callable[[InputSet], None],
        drops: DropCounter,
        on_time_jump: Callable[[int, int], None],
    ) -> None:
        self.node = node
        self._on_set = on_set
        self._drops = drops
        self.received = dict.fromkeys(streams, 0)
        # a set's age when it is complete: the node's clock minus its stamp (what
        # `ros2 topic delay` shows; the camera-to-node time where the stamps come from a clock
        # synchronised with this host's)
        self.delay = RateMeter()
        self.loss = LossMeter()
        # frames the most complete stream had delivered when the last set was made (those
        # after it may still find their match)
        self._frames_at_last_set = 0
        self._last_set_wall = time.monotonic()
        self._last_warning_wall = 0.0
        self._warn_after_s = float(values.sync.warn_after_s)
        self._reported_drops = 0
        self._latest_streams = [name for name in streams if name in LATEST_STREAMS]
        self._latest: dict[str, Any] = {}
        # sets that came before the first camera_info, kept (bounded) until it arrives
        self._before_latest: deque[InputSet] = deque()
        self._queue_size = int(values.sync.queue_size)
        self.sync = ApproximateTimeSync(
            [name for name in streams if name not in LATEST_STREAMS],
            self._emit,
            queue_size=int(values.sync.queue_size),
            slop_ns=round(float(values.sync.slop_s) * 1e9),
            on_time_jump=on_time_jump,
        )
        self._topics = {name: input_topic(name, values) for name in streams}
        # qos_overrides.<topic>.subscription.{reliability,depth,history} parameters override
        # the qos.* defaults per topic, the ROS way (rclpy writes them into the profile it is
        # given: one copy each)
        self._subscriptions = {
            name: [
                node.create_subscription(
                    rclpy_class(msgtype),
                    topic,
                    lambda data, n=name: self._receive(n, data),
                    _copy(qos),
                    raw=True,
                    qos_overriding_options=overridable(),
                )
            ]
            for name, (topic, msgtype) in self._topics.items()
        }
        # a latched twin of each latest-received stream, made only once a publisher that
        # latches (transient local) shows up: made at once, it would put an incompatible-QoS
        # warning in every volatile publisher's log (the usual driver's)
        self._twins_pending = set(self._latest_streams)
        self._twin_timer = (
            node.create_timer(TWIN_CHECK_PERIOD_S, self._add_latched_twins)
            if self._twins_pending
            else None
        )

    def _add_latched_twins(self) -> None:
        from rclpy.qos import DurabilityPolicy

        for name in sorted(self._twins_pending):
            if name in self._latest:  # the volatile subscription gets it: no twin needed
                self._twins_pending.discard(name)
                continue
            topic, msgtype = self._topics[name]
            latching = [
                info
                for info in self.node.get_publishers_info_by_topic(self.topic(name))
                if info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            ]
            if latching:
                self._subscriptions[name].append(
                    self.node.create_subscription(
                        rclpy_class(msgtype),
                        topic,
                        lambda data, n=name: self._receive(n, data),
                        latched_qos(),
                        raw=True,
                    )
                )
                self._twins_pending.discard(name)
        if not self._twins_pending and self._twin_timer is not None:
            self._twin_timer.cancel()

    def topic(self, stream: str) -> str:
        return self.node.resolve_topic_name(self._topics[stream][0])

    def publishers(self) -> dict[str, int]:
        """Publishers matched with each stream's subscription (this node's side of discovery;
        its latched twin's not counted twice)."""
        return {
            name: max(s.get_publisher_count() for s in subscriptions)
            for name, subscriptions in self._subscriptions.items()
        }

    def _receive(self, stream: str, data: bytes) -> None:
        try:
            message = deserialize(data, self._topics[stream][1])
        except Exception as error:  # a corrupt payload must not stop the node
            self._drops.drop('undecodable', f'{self.topic(stream)}: {error}')
            return
        self.received[stream] += 1
        if stream in LATEST_STREAMS:
            self._latest[stream] = message
            if all(name in self._latest for name in self._latest_streams):
                while self._before_latest:
                    stamp, messages, arrival = self._before_latest.popleft()
                    self._on_set(InputSet(stamp, {**messages, **self._latest}, arrival))
        else:
            self.sync.add(stream, stamp_ns(message), message)

    def _emit(self, stamp: int, messages: dict[str, Any]) -> None:
        self._last_set_wall = time.monotonic()
        self.delay.record((self.node.get_clock().now().nanoseconds - stamp) / 1e9)
        self._frames_at_last_set = max(self.received[name] for name in self.sync.streams)
        missing = [name for name in self._latest_streams if name not in self._latest]
        if missing:
            if len(self._before_latest) == self._queue_size:
                self._before_latest.popleft()
                self._drops.drop(
                    'camera_info_missing',
                    f'no {self.topic(missing[0])} received '
                    f'yet ({self._queue_size} sets wait for it; the oldest dropped)',
                )
            self._before_latest.append(InputSet(stamp, messages, time.monotonic()))
            return
        self._on_set(InputSet(stamp, {**messages, **self._latest}, time.monotonic()))

    def loss_percent(self) -> float:
        """The share of the most complete stream's frames that made no set over the last
        seconds (a message of another stream lost on the way, late or dropped), counted up
        to the last set."""
        return self.loss.percent(
            time.monotonic(), self.sync.counters.emitted, self._frames_at_last_set
        )

    def since_last_set_s(self) -> float:
        return time.monotonic() - self._last_set_wall

    def waiting_for(self) -> list[str]:
        """Topics a set is waiting for (never received, or nothing queued to match)."""
        streams = [name for name in self._latest_streams if name not in self._latest]
        publishers = self.publishers()
        return [
            self.topic(name) + ('' if publishers[name] else ' (no publisher)')
            for name in streams + self.sync.waiting_for()
        ]

    def check_stalled(self) -> None:
        """Warn (at most every warn_after_s) when inputs come but never form a set, and once
        when sets start to be lost (a stream lacked a message for some stamp)."""
        counters = self.sync.counters
        dropped = counters.dropped_unmatched + counters.dropped_queue_full + counters.dropped_stale
        if dropped and not self._reported_drops:
            self.node.get_logger().warning(
                f'{dropped} input message(s) dropped: some stream had no message with their '
                'stamp, or a stamp was behind the last set without a new timeline starting '
                '(counted in diagnostics as sync_dropped_*)'
            )
        self._reported_drops = dropped
        now = time.monotonic()
        if (
            sum(self.received.values())
            and now - self._last_set_wall > self._warn_after_s
            and now - self._last_warning_wall > self._warn_after_s
        ):
            self._last_warning_wall = now
            waiting = self.waiting_for() or ['stamps within slop']
            self.node.get_logger().warning(
                f'nothing synchronised for {now - self._last_set_wall:.1f} s; waiting for: '
                f'{", ".join(waiting)}'
            )
