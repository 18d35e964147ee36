"""`tadf-tracker`: grid key points tracked online into a dense displacement field."""

from __future__ import annotations

import sys
import time
from typing import Any

from tadf_ros import contract
from tadf_ros.errors import ConfigError, InputError
from tadf_ros.pipeline.rate_limit import StampRateLimit
from tadf_ros.ros.health import OK, WARN, RateMeter
from tadf_ros.ros.inputs import (
    IMAGE_TRANSPORT_PARAMETERS,
    MASK_PARAMETERS,
    SYNC_PARAMETERS,
    InputSet,
)
from tadf_ros.ros.node_main import spin_node
from tadf_ros.ros.parameters import ParameterSpec, ParameterValues, config_from, config_parameters
from tadf_ros.ros.qos import QOS_PARAMETERS, latched_qos, output_qos, overridable
from tadf_ros.ros.stream_node import StreamNode
from tadf_ros.ros.stream_parameters import AUTOSTART, DIAGNOSTICS_PERIOD
from tadf_ros.ros.tracker_outputs import displacement_cdr, heatmap_cdrs, keypoints_cdr
from tadf_ros.ros.worker import BLAS_THREADS, MAX_WAIT
from tadf_ros.tracking import GridSpec, GridTracker, LucasKanadeConfig, LucasKanadeTracker

PARAMETERS = [
    ParameterSpec('grid.rows', 32, 'key-point grid rows (Hg)', 2, 256),
    ParameterSpec('grid.cols', 32, 'key-point grid columns (Wg)', 2, 256),
    ParameterSpec(
        'grid.margin_px',
        8.0,
        'distance of the outer key points from the image border (px)',
        0.0,
        200.0,
    ),
    ParameterSpec(
        'backend',
        'lucas_kanade',
        'tracking backend: lucas_kanade (frame by frame) '
        'or cotracker3 (windows of 16 frames, results up to 15 frames late)',
        choices=('lucas_kanade', 'cotracker3'),
    ),
    ParameterSpec(
        'cotracker3.checkpoint',
        '',
        'path of the official CoTracker3 online checkpoint (CC-BY-NC 4.0; not shipped)',
    ),
    ParameterSpec(
        'cotracker3.device', 'auto', 'torch device of CoTracker3', choices=('auto', 'cpu', 'cuda')
    ),
    ParameterSpec(
        'cotracker3.height', 384, 'image height fed to CoTracker3 (multiple of 4)', 32, 2048
    ),
    ParameterSpec(
        'cotracker3.width', 512, 'image width fed to CoTracker3 (multiple of 4)', 32, 2048
    ),
    ParameterSpec(
        'cotracker3.visibility_threshold',
        0.5,
        'visibility above which a CoTracker3 point counts as visible',
        0.0,
        1.0,
    ),
    *config_parameters('lk', LucasKanadeConfig),
    *MASK_PARAMETERS,
    *IMAGE_TRANSPORT_PARAMETERS,
    ParameterSpec(
        'inputs.use_camera_info',
        True,
        'wait for left/camera_info (the latest one '
        'received is used) and check its size against the image',
    ),
    ParameterSpec(
        'publish_heatmap',
        True,
        'publish tracking/heatmap and tracking/heatmap/compressed (jpeg)',
        read_only=False,
    ),
    ParameterSpec(
        'heatmap.publish_rate_hz',
        10.0,
        'largest rate of the heatmaps, by their stamps (Hz; 0: every frame); the '
        'displacement and the key points come every frame',
        0.0,
        1000.0,
        read_only=False,
    ),
    ParameterSpec(
        'worker.queue_size',
        4,
        'frames waiting for the tracker; the oldest is dropped (and counted) beyond this',
        1,
        100,
    ),
    MAX_WAIT,
    BLAS_THREADS,
    DIAGNOSTICS_PERIOD,
    *QOS_PARAMETERS,
    *SYNC_PARAMETERS,
    AUTOSTART,
]


class TrackerNode(StreamNode):
    PARAMETERS = PARAMETERS
    JOB = 'tracking'

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tadf_tracker', **kwargs)

    def _configure(self) -> None:
        values = self.values
        spec = GridSpec(values.grid.rows, values.grid.cols, values.grid.margin_px)
        config = config_from(values, 'lk', LucasKanadeConfig)
        self.tracker = GridTracker(spec, self._backend(values, config, spec))
        self._warm_up(config)
        self._pending: dict[int, tuple] = {}
        self.processing_time = RateMeter()
        self._last_visible_fraction = 0.0
        self._heatmap_rate = StampRateLimit()
        image_msg = 'sensor_msgs/msg/Image'
        from msg_adapters.flavours import rclpy_class

        self._outputs = {
            name: self.create_lifecycle_publisher(
                rclpy_class(msgtype), name, output_qos(), qos_overriding_options=overridable()
            )
            for name, msgtype in (
                (contract.TRACKING_DISPLACEMENT, image_msg),
                (contract.TRACKING_KEYPOINTS, 'sensor_msgs/msg/PointCloud2'),
                (contract.TRACKING_HEATMAP, image_msg),
                (contract.TRACKING_HEATMAP_COMPRESSED, 'sensor_msgs/msg/CompressedImage'),
            )
        }
        self._reference_publisher = self.create_lifecycle_publisher(
            rclpy_class('std_msgs/msg/Header'), contract.TRACKING_REFERENCE, latched_qos()
        )
        streams = (
            ['image']
            + (['camera_info'] if values.inputs.use_camera_info else [])
            + (['mask'] if values.inputs.use_mask else [])
        )
        self._start_streams(values, streams)
        self.get_logger().info(
            f'tracking a {spec.rows} x {spec.cols} grid on {self.inputs.topic("image")} '
            f'(synchronised with {", ".join(streams[1:]) or "nothing"})'
        )

    @staticmethod
    def _warm_up(config: LucasKanadeConfig) -> None:
        """Small synthetic frames through the same decoding, tracking and output code, so that
        the first real frame does not pay first-call costs."""
        import numpy as np

        from msg_adapters import array_to_compressed_image, compressed_image_to_rgb8

        rng = np.random.default_rng(0)
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        rgb = compressed_image_to_rgb8(
            array_to_compressed_image(rgb, 'jpeg', stamp_ns=0, frame_id='')
        )
        tracker = GridTracker(GridSpec(4, 4, 6.0), LucasKanadeTracker(config, (4, 4)))
        tracker.process(rgb)
        result = tracker.process(np.roll(rgb, 1, axis=1))
        displacement_cdr(result, 0, '')
        keypoints_cdr(result, 0, '')
        heatmap_cdrs(result, rgb, 0, '')

    @staticmethod
    def _backend(values: ParameterValues, config: LucasKanadeConfig, spec: GridSpec) -> object:
        if values.backend == 'lucas_kanade':
            return LucasKanadeTracker(config, (spec.rows, spec.cols))
        from tadf_ros.torch_device import select_device
        from tadf_ros.tracking.cotracker3.backend import (
            CHECKPOINT_HELP,
            CoTracker3Backend,
            load_checkpoint,
        )

        if not values.cotracker3.checkpoint:
            raise ConfigError(
                f'backend cotracker3: cotracker3.checkpoint is not set. {CHECKPOINT_HELP}'
            )
        resolution = (values.cotracker3.height, values.cotracker3.width)
        if resolution[0] % 4 or resolution[1] % 4:
            raise ConfigError(
                f'cotracker3.height and width must be multiples of 4, got {resolution}'
            )
        device = str(select_device(values.cotracker3.device))
        return CoTracker3Backend(
            load_checkpoint(values.cotracker3.checkpoint, device),
            resolution,
            visibility_threshold=values.cotracker3.visibility_threshold,
        )

    def _process(self, item: InputSet) -> None:
        stamp_ns, messages, arrival = item
        started = time.monotonic()
        try:
            frame = self._decode(messages)
        except InputError as error:
            self.drops.drop(error.cause, str(error))
            return
        if self._take_reset_request():
            self.tracker.reset()
            self._pending.clear()
        if self.tracker.has_reference and frame.shape != self.tracker.image_shape:
            self.drops.drop(
                'size_mismatch',
                f'image is {frame.shape[1]} x {frame.shape[0]}, '
                f'the reference {self.tracker.image_shape[1]} x '
                f'{self.tracker.image_shape[0]} (reset the reference to change)',
            )
            return
        new_reference = not self.tracker.has_reference
        results = self.tracker.push(frame.rgb, frame.excluded)
        if new_reference:
            self._publish_reference(stamp_ns, frame.frame_id)
        self._pending[self.tracker.frame_index] = (stamp_ns, frame.frame_id, frame.rgb, arrival)
        for result in results:
            pending = self._pending.pop(result.frame_index)
            self._publish(result, *pending)
            self.get_logger().debug(
                f'frame {pending[0] / 1e9:.3f} s: {result.visible_fraction:.0%} of the key '
                f'points visible, {(time.monotonic() - started) * 1e3:.0f} ms'
            )
        self.processing_time.record(time.monotonic() - started)

    def _publish_reference(self, stamp_ns: int, frame_id: str) -> None:
        from msg_adapters import RCLPY, header

        self._reference_publisher.publish(header(RCLPY, stamp_ns, frame_id))
        self.get_logger().info(
            f'new reference at {stamp_ns / 1e9:.3f} s (published on '
            f'{self.resolve_topic_name(contract.TRACKING_REFERENCE)})'
        )

    def _publish(self, result: Any, stamp_ns: int, frame_id: str, rgb: Any, arrival: float) -> None:
        with self.publish_time.timing():
            self._publish_outputs(result, stamp_ns, frame_id, rgb)
        self._last_visible_fraction = result.visible_fraction
        self.output_rate.record(time.monotonic() - arrival)

    def _publish_outputs(self, result: Any, stamp_ns: int, frame_id: str, rgb: Any) -> None:
        # the dense field is interpolated only while someone subscribes (the deformation node
        # interpolates its own from the key points)
        displacement = self._outputs[contract.TRACKING_DISPLACEMENT]
        if displacement.get_subscription_count():
            displacement.publish(displacement_cdr(result, stamp_ns, frame_id))
        self._outputs[contract.TRACKING_KEYPOINTS].publish(
            keypoints_cdr(result, stamp_ns, frame_id)
        )
        heatmaps = [
            self._outputs[topic]
            for topic in (contract.TRACKING_HEATMAP, contract.TRACKING_HEATMAP_COMPRESSED)
        ]
        # drawn only while someone subscribes (10 ms of a 640 x 512 frame), as image_transport
        if (
            self.values.publish_heatmap
            and any(publisher.get_subscription_count() for publisher in heatmaps)
            and self._heatmap_rate.passes(stamp_ns, self.values.heatmap.publish_rate_hz)
        ):
            for publisher, data in zip(
                heatmaps, heatmap_cdrs(result, rgb, stamp_ns, frame_id), strict=True
            ):
                publisher.publish(data)

    def _diagnose(self) -> None:
        _, processing, _ = self.processing_time.summary()
        level, message = OK, 'tracking'
        if not self.tracker.has_reference:
            level, message = WARN, 'waiting for synchronised input'
        elif self._last_visible_fraction < 0.2:
            level, message = WARN, 'fewer than 20 % of the key points are visible'
        self._publish_status(
            level,
            message,
            {
                'processing_median_ms': f'{processing * 1e3:.1f}',
                'visible_fraction': f'{self._last_visible_fraction:.3f}',
            },
        )


def main() -> None:
    sys.exit(spin_node(TrackerNode))
