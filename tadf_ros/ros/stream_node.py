"""What both nodes share: the lifecycle (managed node), synchronised inputs into a worker that
never blocks, counted drops, the reset service, stamps that jump back, and /diagnostics.

Lifecycle: created, the node declares its parameters (unconfigured); configure builds its work
(model, publishers, subscriptions); activate starts frames and publishing; deactivate stops
both and keeps what was built; cleanup tears it down. ``autostart``, called once the node is
built, configures and activates it (``lifecycle.autostart``, default).
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from tadf_ros import contract
from tadf_ros.errors import InputError, TadfError
from tadf_ros.geometry.rectification import Rectifiers
from tadf_ros.pipeline.input_frame import InputFrame
from tadf_ros.ros.health import OK, DropCounter, RateMeter, diagnostic_array
from tadf_ros.ros.input_decoding import decode
from tadf_ros.ros.inputs import InputSet, SynchronisedInputs
from tadf_ros.ros.parameters import ParameterSpec, ParameterValues, declare, take_given
from tadf_ros.ros.qos import input_qos
from tadf_ros.ros.worker import LatestWorker, limit_blas_threads, limit_opencv_threads
from tadf_ros.tracking.instruments import InstrumentDetector, detects

ENTITY_KINDS = ('subscriptions', 'publishers', 'services', 'clients', 'timers')


class StreamNode(LifecycleNode):
    """A managed node; subclasses give ``PARAMETERS`` and build their work in ``_configure``."""

    PARAMETERS: list[ParameterSpec] = []
    JOB = ''  # the diagnostics status is named '<node name>: <JOB>'

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, automatically_declare_parameters_from_overrides=True, **kwargs)
        from diagnostic_msgs.msg import DiagnosticArray

        self.given_parameters = take_given(self, self.PARAMETERS)
        self.values = self._declare_parameters()
        self.drops = DropCounter(self.get_logger())
        self.output_rate = RateMeter()
        self.decode_time, self.publish_time = RateMeter(), RateMeter()
        self._reset_requested = False
        self._warned: set[str] = set()
        self._failures_logged: set[tuple] = set()  # (exception type, where it was raised)
        # parameter -> what else a new value at run time needs besides ``values`` (a new
        # detector, the session's configuration); the read-only ones rclpy refuses
        self.runtime_handlers: dict[str, Callable[[Any], None]] = {}
        self._diagnostics = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, 10)
        self.create_timer(self.values.diagnostics_period_s, self._diagnose_safely)
        self.add_on_set_parameters_callback(self._parameters_set)
        self.worker: LatestWorker | None = None
        self.inputs: SynchronisedInputs | None = None
        self._active = False
        self.frames_while_inactive = 0
        self._configured: dict[str, list] | None = None  # entities configure created
        self._configure_error: TadfError | None = None
        self._autostarting = False

    def autostart(self) -> None:
        """With ``lifecycle.autostart``, configure and activate (once built); TadfError with
        the reason when configure fails (spin_node ends the process with it)."""
        if not self.values.lifecycle.autostart:
            return
        self._autostarting = True  # configure's failure is raised here, not logged
        configured = self.trigger_configure() == TransitionCallbackReturn.SUCCESS
        self._autostarting = False
        if not configured:
            raise self._configure_error or TadfError('configure failed')
        self.trigger_activate()

    def _declare_parameters(self) -> ParameterValues:
        """Declare PARAMETERS; name -> value."""
        return declare(self, self.PARAMETERS, self.given_parameters)

    # lifecycle ---------------------------------------------------------------------------
    @property
    def status_name(self) -> str:
        """'/endoscope/tadf_tracker: tracking': unique per namespace (two endoscopes)."""
        return f'{self.get_fully_qualified_name()}: {self.JOB}'

    @property
    def lifecycle_state(self) -> str:
        """'unconfigured', 'inactive', 'active', 'finalized' or a transition's name."""
        return self._state_machine.current_state[1]

    def _entities(self) -> dict[str, list]:
        return {kind: list(getattr(self, kind)) for kind in ENTITY_KINDS}

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        before = self._entities()
        try:
            self._configure()
        except Exception as error:  # noqa: BLE001 - a failed configure leaves it unconfigured
            if not isinstance(error, TadfError):
                error = TadfError(f'{type(error).__name__}: {error}')
            self._configure_error = error
            if not self._autostarting:
                self.get_logger().error(f'configure failed: {error}')
            self.close()  # what it started (a trainer process) ends with it
            self._destroy(self._created_since(before))
            return TransitionCallbackReturn.FAILURE
        self._configured = self._created_since(before)
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._tear_down()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._tear_down()
        return super().on_shutdown(state)

    def finish(self) -> None:
        """What configure built, torn down (the end of the process, in any state)."""
        self._active = False
        self._tear_down()

    def _tear_down(self) -> None:
        if self._configured is None:
            return
        self.close()
        configured, self._configured = self._configured, None
        self._destroy(configured)
        self.worker = self.inputs = None

    def _created_since(self, before: dict[str, list]) -> dict[str, list]:
        """The entities of each kind that did not exist in ``before``."""
        return {
            kind: [entity for entity in entities if all(entity is not old for old in before[kind])]
            for kind, entities in self._entities().items()
        }

    def _destroy(self, entities: dict[str, list]) -> None:
        for subscription in entities['subscriptions']:
            self.destroy_subscription(subscription)
        for publisher in entities['publishers']:
            self.destroy_lifecycle_publisher(publisher)
        for service in entities['services']:
            self.destroy_service(service)
        for client in entities['clients']:
            self.destroy_client(client)
        for timer in entities['timers']:
            self.destroy_timer(timer)

    def _configure(self) -> None:
        raise NotImplementedError

    def _start_streams(self, values: ParameterValues, streams: list[str]) -> None:
        """Subscribe to ``streams``; synchronised sets go to ``_process`` in the worker."""
        from std_srvs.srv import Trigger

        self._instruments = (
            InstrumentDetector(values.instruments.max_saturation)
            if detects(values.inputs.instrument_detection, 'mask' in streams)
            else None
        )
        self._rectifiers = Rectifiers() if values.inputs.rectify else None
        limit_blas_threads(values.worker.blas_threads)
        limit_opencv_threads(values.worker.blas_threads)
        self.worker = LatestWorker(
            self._process, values.worker.queue_size, self._failed, values.worker.max_wait_s
        )
        self.inputs = SynchronisedInputs(
            self, streams, input_qos(values), values, self._queue, self.drops, self._time_jumped
        )
        self.create_service(Trigger, '~/reset_reference', self._reset)
        self.runtime_handlers['instruments.max_saturation'] = self._set_max_saturation

    def _set_max_saturation(self, value: float) -> None:
        if self._instruments is not None:
            self._instruments = InstrumentDetector(float(value))

    def _parameters_set(self, parameters: list) -> Any:
        """A change of a parameter that may change at run time (rclpy refuses the read-only
        ones with a reason before this): its handler runs, and ``values`` holds it."""
        from rcl_interfaces.msg import SetParametersResult

        for parameter in parameters:
            handler = self.runtime_handlers.get(parameter.name)
            if handler is None:
                continue
            try:
                handler(parameter.value)
            except (TadfError, ValueError) as error:
                return SetParametersResult(successful=False, reason=f'{parameter.name}: {error}')
        for parameter in parameters:
            if parameter.name in self.values:
                self.values[parameter.name] = parameter.value
        return SetParametersResult(successful=True)

    def _process(self, item: InputSet) -> None:
        raise NotImplementedError

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(message)

    def _decode(self, messages: dict[str, Any]) -> InputFrame:
        """The synchronised set decoded, with detected instruments excluded where asked."""
        with self.decode_time.timing():
            frame = decode(messages, self._rectifiers)
        depth = messages.get('depth')
        if depth is not None and depth.header.frame_id != frame.frame_id:
            self._warn_once(
                'depth_frame',
                f'depth/image is in frame {depth.header.frame_id!r}, '
                f'the left image in {frame.frame_id!r}: the depth is used as if it '
                'were registered to the left image',
            )
        if frame.intrinsics is not None and np.any(frame.intrinsics.d):
            self._warn_once(
                'distortion',
                'left camera_info has non-zero distortion D and inputs.rectify is false: the '
                'images are used as rectified (image_rect), D is ignored',
            )
        if self._instruments is None:
            return frame
        excluded = frame.excluded | self._instruments.excluded(frame.rgb)
        if excluded.all():
            raise InputError(
                'mask_all_excluded', 'mask and detected instruments exclude every pixel'
            )
        return replace(frame, excluded=excluded)

    def _diagnose(self) -> None:
        raise NotImplementedError

    def _diagnose_safely(self) -> None:
        """A failing diagnostics report is counted (internal_error), not the node's end; an
        unconfigured node reports only its state; nothing is sent once the context is shut
        down (SIGINT)."""
        if not self.context.ok():
            return
        try:
            if self.inputs is None:
                self._diagnostics.publish(
                    diagnostic_array(
                        self,
                        self.status_name,
                        OK,
                        f'{self.lifecycle_state}: not configured',
                        {'lifecycle_state': self.lifecycle_state},
                    )
                )
            else:
                self._diagnose()
        except Exception as error:  # noqa: BLE001 - a bug in a report must not stop the node
            if self.context.ok():
                self._failed(error)

    def _queue(self, item: InputSet) -> None:
        if not self._active:
            self.frames_while_inactive += 1
            return
        self.worker.put(item, item.arrival)

    def _time_jumped(self, previous_ns: int, stamp_ns: int) -> None:
        self._reset_requested = True
        self.get_logger().warning(
            f'input stamps jumped back ({previous_ns / 1e9:.3f} s -> '
            f'{stamp_ns / 1e9:.3f} s, a looping bag?): new reference'
        )

    def _reset(self, request: Any, response: Any) -> Any:
        self._reset_requested = True
        response.success, response.message = True, 'the next frame becomes the reference'
        return response

    def _take_reset_request(self) -> bool:
        requested, self._reset_requested = self._reset_requested, False
        return requested

    def _failed(self, error: Exception) -> None:
        """A bug in the work or in a report (bad input raises InputError instead): counted as
        internal_error, and its traceback logged once per place it was raised from."""
        raised_at = traceback.extract_tb(error.__traceback__)[-1:]
        place = (type(error).__name__, *[(f.filename, f.lineno) for f in raised_at])
        if place not in self._failures_logged:
            self._failures_logged.add(place)
            self.get_logger().error(
                'internal error (a bug: please report it with this traceback; the frame is '
                'skipped and counted as skipped.internal_error, and this traceback is not '
                'logged again):\n' + ''.join(traceback.format_exception(error)).rstrip()
            )
        self.drops.drop('internal_error', f'{type(error).__name__}: {error}')

    def _publish_status(self, level: int, message: str, values: dict[str, Any]) -> None:
        """One DiagnosticStatus with ``values`` and the stream counters every node has."""
        if self._active:
            self.inputs.check_stalled()
        else:
            message = f'{self.lifecycle_state}: {message}'
        rate, latency, latency_p95 = self.output_rate.summary()
        _, work, work_p95 = self.worker.work.summary()
        counters = self.inputs.sync.counters
        _, delay, delay_p95 = self.inputs.delay.summary()
        values = {
            **values,
            'lifecycle_state': self.lifecycle_state,
            'frames_while_inactive': self.frames_while_inactive,
            'output_rate_hz': f'{rate:.2f}',
            'latency_median_ms': f'{latency * 1e3:.1f}',
            'latency_p95_ms': f'{latency_p95 * 1e3:.1f}',
            'work_median_ms': f'{work * 1e3:.1f}',
            'work_p95_ms': f'{work_p95 * 1e3:.1f}',
            'decode_median_ms': f'{self.decode_time.summary()[1] * 1e3:.1f}',
            'publish_median_ms': f'{self.publish_time.summary()[1] * 1e3:.1f}',
            'frames_published': self.output_rate.count,
            'input_delay_median_ms': f'{delay * 1e3:.1f}',
            'input_delay_p95_ms': f'{delay_p95 * 1e3:.1f}',
            'input_loss_percent': f'{self.inputs.loss_percent():.1f}',
            'since_last_set_s': f'{self.inputs.since_last_set_s():.1f}',
            'worker_dropped_frames': self.worker.dropped,
            'worker_dropped_stale': self.worker.dropped_stale,
            'sync_sets': counters.emitted,
            'sync_dropped_queue_full': counters.dropped_queue_full,
            'sync_dropped_unmatched': counters.dropped_unmatched,
            'sync_dropped_stale': counters.dropped_stale,
            'time_jumps_back': counters.time_jumps_back,
            'skipped_inputs': self.drops.total,
            **{f'skipped.{cause}': count for cause, count in self.drops.counts.items()},
            **{f'received.{stream}': count for stream, count in self.inputs.received.items()},
            **{f'publishers.{stream}': count for stream, count in self.inputs.publishers().items()},
        }
        self._diagnostics.publish(diagnostic_array(self, self.status_name, level, message, values))

    def close(self) -> None:
        """Stop the worker (what configure started); safe in any state."""
        if self.worker is not None:
            self.worker.stop(drain=False)
