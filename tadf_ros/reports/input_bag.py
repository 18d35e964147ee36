"""The input bag a `tadf-demo` run played, read back for its report: its topics in whichever
transport it holds them, and its frames decoded."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bags.reading import topic_messages
from msg_adapters import (
    any_image_to_depth_m,
    any_image_to_mask,
    any_image_to_rgb8,
    camera_info_to_intrinsics,
    deserialize,
    stamp_ns,
)
from tadf_ros import contract
from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import BagError
from tadf_ros.tracking.instruments import InstrumentDetector


@dataclass(frozen=True)
class InputBag:
    """The bag a run played, and where the nodes' input topics are in it: ``remap`` maps a
    topic of the bag to the name it was played as (none: the bag holds the nodes' names)."""

    path: Path
    namespace: str
    remap: Mapping[str, str] = field(default_factory=dict)

    def recorded_topic(self, topic: str) -> str:
        """The bag's name of the topic played as ``topic`` (relative to the namespace)."""
        played = contract.in_namespace(self.namespace, topic)
        recorded = [old for old, new in self.remap.items() if new == played]
        return recorded[0] if recorded else played

    def stream(self, stream: str) -> list[Any]:
        """The messages of an input stream (a key of contract.STREAMS) in whichever transport
        the bag holds it (raw where it holds several), deserialised."""
        parameter = contract.TRANSPORT_PARAMETER.get(stream)
        for transport in contract.TRANSPORTS[parameter] if parameter else ('raw',):
            topic = self.recorded_topic(contract.stream_topic(stream, transport)[0])
            found = topic_messages(self.path, topic)
            if found:
                return [deserialize(data, msgtype) for _, data, msgtype in found]
        return []


def input_stamps(bag: InputBag) -> np.ndarray:
    return np.array(sorted(stamp_ns(message) for message in bag.stream('image')), np.int64)


def _input_arrays(
    bag: InputBag, stream: str, stamps: np.ndarray, convert
) -> list[np.ndarray | None]:
    """``convert``ed messages of an input stream, one per stamp (None where missing)."""
    by_stamp = {stamp_ns(message): message for message in bag.stream(stream)}
    return [convert(by_stamp[int(stamp)]) if int(stamp) in by_stamp else None for stamp in stamps]


@dataclass(frozen=True)
class InputFrames:
    """The input bag's left images, depths and masks, one per stamp (None where missing), read
    once for every score that needs them."""

    images: list[np.ndarray]
    depths: list[np.ndarray | None]
    masks: list[np.ndarray | None]

    @classmethod
    def read(cls, bag: InputBag, stamps: np.ndarray) -> InputFrames:
        images = _input_arrays(bag, 'image', stamps, any_image_to_rgb8)
        if not images or any(image is None for image in images):
            raise BagError(f'{bag.path} lacks left images for some published stamps')
        return cls(
            images,
            _input_arrays(bag, 'depth', stamps, any_image_to_depth_m),
            _input_arrays(bag, 'mask', stamps, any_image_to_mask),
        )

    def excluded(self, index: int, detector: InstrumentDetector) -> np.ndarray:
        """The frame's mask, or without one its instruments found by colour (as the nodes do
        by default)."""
        mask = self.masks[index]
        return mask if mask is not None else detector.excluded(self.images[index])


def input_intrinsics(bag: InputBag) -> CameraIntrinsics:
    for message in bag.stream('camera_info'):
        return camera_info_to_intrinsics(message)
    raise BagError(f'{bag.path} holds no {bag.recorded_topic(contract.LEFT_CAMERA_INFO)}')
