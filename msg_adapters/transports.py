"""An image stream's message in whichever image_transport carried it (an Image, or the
CompressedImage of `compressed` / `compressedDepth`), decoded to numpy."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.compressed import (
    compressed_depth_to_depth_m,
    compressed_image_to_mask,
    compressed_image_to_rgb8,
)
from msg_adapters.flavours import msgtype_of
from msg_adapters.image import image_to_depth_m, image_to_mask, image_to_rgb8

COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'


def _compressed(msg: Any) -> bool:
    return msgtype_of(msg) == COMPRESSED_IMAGE


def any_image_to_rgb8(msg: Any) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour or grey Image or CompressedImage."""
    return compressed_image_to_rgb8(msg) if _compressed(msg) else image_to_rgb8(msg)


def any_image_to_mask(msg: Any) -> np.ndarray:
    """The bool mask (True where excluded) of a mono Image or CompressedImage."""
    return compressed_image_to_mask(msg) if _compressed(msg) else image_to_mask(msg)


def any_image_to_depth_m(msg: Any) -> np.ndarray:
    """Float32 metres (NaN where invalid) of a depth Image or a compressedDepth message."""
    return compressed_depth_to_depth_m(msg) if _compressed(msg) else image_to_depth_m(msg)
