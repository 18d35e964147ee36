"""Where an instrument acts: the tip of each excluded region that enters over the image border
(its pixel farthest from where it crosses the border). Tissue hidden near a tip may be held by
the jaws and pulled; tissue hidden under a shaft lies still."""

from __future__ import annotations

import cv2
import numpy as np

# the mask is searched at this fraction of its resolution: a tip within a few pixels is enough
TIP_SEARCH_SCALE = 4


def instrument_tips(excluded: np.ndarray) -> np.ndarray:
    """(K, 2) pixels (u, v), one per 8-connected excluded region of ``excluded`` (H, W) bool
    that touches the image border; none for a region inside the image (a highlight)."""
    small = cv2.resize(
        excluded.astype(np.uint8),
        None,
        fx=1.0 / TIP_SEARCH_SCALE,
        fy=1.0 / TIP_SEARCH_SCALE,
        interpolation=cv2.INTER_NEAREST,
    )
    count, labels = cv2.connectedComponents(small, connectivity=8)
    border = np.zeros(small.shape, bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    tips = []
    for label in range(1, count):
        region = labels == label
        entry = region & border
        if not entry.any():
            continue
        from_entry = cv2.distanceTransform((~entry).astype(np.uint8), cv2.DIST_L2, 3)
        row, column = np.unravel_index(np.argmax(np.where(region, from_entry, -1.0)), region.shape)
        tips.append(((column + 0.5) * TIP_SEARCH_SCALE - 0.5, (row + 0.5) * TIP_SEARCH_SCALE - 0.5))
    return np.array(tips, np.float64).reshape(-1, 2)
