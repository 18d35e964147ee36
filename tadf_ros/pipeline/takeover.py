"""The takeover gate: when the model's deformation replaces the live estimate, and when it
hands back. The project's key rule, kept apart from the session that applies it."""

from __future__ import annotations

from collections import deque

import numpy as np


class TakeoverGate:
    """Takes each frame's agreement between the model and the live estimate: their median
    3D difference (m) and, in the image, the median distance between where the model puts the
    points and the tracked pixels (px). The model is trusted once the 3D difference is at most
    ``agreement_m`` and the image distance at most ``image_agreement_px`` (0: not checked),
    both over a full window of ``window_frames`` frames (median) and in the frame; it hands back
    at the first frame whose 3D difference exceeds twice its limit or whose own image distance
    1.5 x its limit (a model snapshot grows worse with every frame it has not trained on)."""

    def __init__(self, window_frames: int) -> None:
        self.trusted = False
        self.difference_m = float('nan')
        self._image: deque[float] = deque(maxlen=window_frames)

    def reset(self) -> None:
        """A new reference: nothing agreed yet."""
        self.trusted = False
        self.difference_m = float('nan')
        self._image.clear()

    @property
    def image_difference_px(self) -> float:
        """The median of the window's image distances (NaN before any)."""
        return float(np.median(self._image)) if self._image else float('nan')

    def observe(
        self,
        difference_m: float,
        image_difference_px: float | None,
        agreement_m: float,
        image_agreement_px: float,
    ) -> bool:
        """This frame's agreement (``image_difference_px`` None: no point both estimate, the
        3D difference then inf); returns whether the model is trusted for the frame."""
        self.difference_m = difference_m
        if image_difference_px is not None:
            self._image.append(image_difference_px)
        window = self._image
        checks_image = image_agreement_px > 0
        if self.trusted:
            self.trusted = difference_m <= 2 * agreement_m and (
                not checks_image or (bool(window) and window[-1] <= 1.5 * image_agreement_px)
            )
        else:
            self.trusted = difference_m <= agreement_m and (
                not checks_image
                or (
                    len(window) == window.maxlen
                    and self.image_difference_px <= image_agreement_px
                    and window[-1] <= image_agreement_px
                )
            )
        return self.trusted
