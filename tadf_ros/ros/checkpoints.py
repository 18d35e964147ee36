"""The deformation node's checkpoints: resumed at configure, written by ~/save_checkpoint,
every autosave period (a killed node loses at most one period of training) and at close."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tadf_ros.errors import CheckpointError, ConfigError, TadfError
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.ros.parameters import ParameterValues


class Autosave:
    """Calls ``save`` every ``period_s`` while ``iteration()`` (None: nothing to save) has moved
    since the last save; a failure is counted in ``failures`` and logged once per cause, and
    the node goes on."""

    def __init__(
        self,
        period_s: float,
        save: Callable[[], Any],
        iteration: Callable[[], int | None],
        logger: Any,
    ) -> None:
        self.failures = 0
        self._save, self._iteration, self._logger = save, iteration, logger
        self._stop = threading.Event()
        threading.Thread(
            target=self._run, args=(period_s,), name='checkpoint_autosave', daemon=True
        ).start()

    def stop(self) -> None:
        self._stop.set()

    def _run(self, period_s: float) -> None:
        saved_iteration, last_error = None, ''
        while not self._stop.wait(period_s):
            iteration = self._iteration()
            if iteration is None or iteration == saved_iteration:
                continue
            try:
                saved_iteration = iteration
                self._save()
            except TadfError as error:
                self.failures += 1
                if str(error) != last_error:
                    self._logger.error(
                        f'autosave failed: {error} (counted as autosave_failures; the node goes on)'
                    )
                last_error = str(error)


class NodeCheckpoints:
    """Created by the node's configure from its ``checkpoint.*`` values, after its session."""

    def __init__(self, node: Any, session: DeformationSession, values: ParameterValues) -> None:
        from std_srvs.srv import Trigger

        self._node, self._session = node, session
        self._save_path = values.checkpoint.save_path
        self._lock = threading.Lock()  # the autosave, the service and the close write one file
        if values.checkpoint.resume_path:
            self._resume(Path(values.checkpoint.resume_path), values)
        period = values.checkpoint.autosave_period_s
        self.autosave = (
            Autosave(period, self.save, self._trained_iteration, node.get_logger())
            if self._save_path and period > 0
            else None
        )
        node.create_service(Trigger, '~/save_checkpoint', self._service)

    def _resume(self, path: Path, values: ParameterValues) -> None:
        logger = self._node.get_logger()
        try:
            iteration = self._session.resume(path)
        except CheckpointError as error:
            if not values.checkpoint.start_fresh_if_unreadable:
                raise
            logger.error(f'{error}; starting fresh (checkpoint.start_fresh_if_unreadable)')
            return
        logger.info(f'resumed from {path} at iteration {iteration}')

    def _trained_iteration(self) -> int | None:
        """The model's iteration while there is something to save."""
        session = self._session
        if not session.can_save:
            return None
        return session.model.background.progress.iteration

    def save(self) -> str:
        if not self._save_path:
            raise ConfigError('checkpoint.save_path is not set')
        with self._lock:
            return str(self._session.save_checkpoint(Path(self._save_path)))

    def _service(self, request: Any, response: Any) -> Any:
        try:
            response.message = f'saved {self.save()}'
            response.success = True
        except TadfError as error:
            response.success, response.message = False, str(error)
        return response

    def stop_autosave(self) -> None:
        if self.autosave is not None:
            self.autosave.stop()

    def save_at_close(self) -> None:
        """Write the checkpoint where one is configured (after the worker stopped)."""
        if not (self._save_path and self._session.can_save):
            return
        logger = self._node.get_logger()
        try:
            logger.info(f'saved {self.save()}')
        except TadfError as error:
            logger.error(f'checkpoint not saved: {error}')
