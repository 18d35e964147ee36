"""Subscriptions to the contract's input topics, synchronised by stamp into decoded frames."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from msg_adapters import deserialize, stamp_ns
from msg_adapters.flavours import rclpy_class
from tadf_ros.contract import STREAMS
from tadf_ros.pipeline.sync import ApproximateTimeSync
from tadf_ros.ros.health import DropCounter
from tadf_ros.ros.parameters import ParameterSpec
from tadf_ros.tracking.instruments import DETECTION_MODES

SYNC_PARAMETERS = [
    ParameterSpec('sync.queue_size', 10, 'messages kept per input stream while waiting for a '
                  'match', 1, 1000),
    ParameterSpec('sync.slop_s', 0.01, 'largest stamp difference (s) within a synchronised set',
                  0.0, 1.0),
    ParameterSpec('sync.warn_after_s', 3.0, 'warn when inputs arrive but nothing has '
                  'synchronised for this long (s)', 0.5, 600.0),
]

MASK_PARAMETERS = [
    ParameterSpec('inputs.use_mask', True, 'synchronise with mask/image and exclude its pixels '
                  '(tools) from tracking and deformation'),
    ParameterSpec('inputs.instrument_detection', 'when_no_mask', 'find instruments and specular '
                  'highlights by their low saturation and exclude them too: never, when_no_mask '
                  '(inputs.use_mask false) or always', choices=DETECTION_MODES),
    ParameterSpec('instruments.max_saturation', 0.27, 'HSV saturation below which a pixel counts '
                  'as instrument or highlight', 0.01, 0.99),
]


class SynchronisedInputs:
    """Raw (CDR) subscriptions to ``streams``; each matched set goes to ``on_set``."""

    def __init__(self, node: Any, streams: list[str], qos: Any, values: dict[str, Any],
                 on_set: Callable[[int, dict[str, Any], float], None], drops: DropCounter,
                 on_time_jump: Callable[[int, int], None]) -> None:
        self.node = node
        self._on_set = on_set
        self._drops = drops
        self.received = dict.fromkeys(streams, 0)
        self._last_set_wall = time.monotonic()
        self._last_warning_wall = 0.0
        self._warn_after_s = float(values['sync.warn_after_s'])
        self._reported_drops = 0
        self.sync = ApproximateTimeSync(
            streams, self._emit, queue_size=int(values['sync.queue_size']),
            slop_ns=round(float(values['sync.slop_s']) * 1e9), on_time_jump=on_time_jump)
        self._subscriptions = [
            node.create_subscription(rclpy_class(STREAMS[name][1]), STREAMS[name][0],
                                     lambda data, n=name: self._receive(n, data), qos, raw=True)
            for name in streams]

    def topic(self, stream: str) -> str:
        return self.node.resolve_topic_name(STREAMS[stream][0])

    def _receive(self, stream: str, data: bytes) -> None:
        try:
            message = deserialize(data, STREAMS[stream][1])
        except Exception as error:  # a corrupt payload must not stop the node
            self._drops.drop('undecodable', f'{self.topic(stream)}: {error}')
            return
        self.received[stream] += 1
        self.sync.add(stream, stamp_ns(message), message)

    def _emit(self, stamp: int, messages: dict[str, Any]) -> None:
        self._last_set_wall = time.monotonic()
        self._on_set(stamp, messages, time.monotonic())

    def check_stalled(self) -> None:
        """Warn (at most every warn_after_s) when inputs come but never form a set, and once
        when sets start to be lost (a stream lacked a message for some stamp)."""
        counters = self.sync.counters
        dropped = counters.dropped_unmatched + counters.dropped_queue_full
        if dropped and not self._reported_drops:
            self.node.get_logger().warning(
                f'{dropped} input message(s) dropped unmatched: some stream had no message '
                f'with their stamp (counted in diagnostics as sync_dropped_*)')
        self._reported_drops = dropped
        now = time.monotonic()
        if (sum(self.received.values()) and now - self._last_set_wall > self._warn_after_s
                and now - self._last_warning_wall > self._warn_after_s):
            self._last_warning_wall = now
            waiting = [self.topic(s) for s in self.sync.waiting_for()] or ['stamps within slop']
            self.node.get_logger().warning(
                f'nothing synchronised for {now - self._last_set_wall:.1f} s; waiting for: '
                f'{", ".join(waiting)}')
