"""The periodic checkpoint of a node whose model trains: a killed node loses at most one
period of training."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from tadf_ros.errors import TadfError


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
