"""What is scored is what is published: `tadf-eval` (SequenceData) and the deformation node
(the bag converted from the same folder, decoded as the node decodes it, its default session)
see the same depth in every frame, and so the same reference points."""

import numpy as np

from bags.reading import topic_messages
from msg_adapters import deserialize, stamp_ns
from tadf_ros import contract
from tadf_ros.evaluation.sequence_data import SequenceData
from tadf_ros.nodes.deformation_parameters import parameter_values, session_config
from tadf_ros.pipeline.session import DeformationSession
from tadf_ros.ros.input_decoding import decode
from tadf_ros.tracking.grid import GridSpec


def _node_frames(bag):
    """The bag's synchronised input sets, decoded as the deformation node decodes them."""
    streams = {'image': contract.LEFT_IMAGE, 'camera_info': contract.LEFT_CAMERA_INFO,
               'depth': contract.DEPTH_IMAGE, 'mask': contract.MASK_IMAGE}  # fmt: skip
    by_stamp: dict[int, dict] = {}
    for stream, topic in streams.items():
        for _, data, msgtype in topic_messages(bag, contract.in_namespace('/endoscope', topic)):
            message = deserialize(data, msgtype)
            by_stamp.setdefault(stamp_ns(message), {})[stream] = message
    return [decode(by_stamp[stamp]) for stamp in sorted(by_stamp)]


def test_evaluation_and_the_node_prepare_the_same_depth(small_phantom, phantom_bag):
    data = SequenceData.load(small_phantom, GridSpec(rows=12, cols=16, margin_px=6.0))
    session = DeformationSession(session_config(parameter_values({})), lambda *_: None)
    node_frames = [session.config.depth.prepared(frame) for frame in _node_frames(phantom_bag)]
    assert len(node_frames) == len(data.frames)
    for offline, node in zip(data.frames, node_frames, strict=True):
        np.testing.assert_array_equal(offline.excluded, node.excluded)
        # what either uses: the tissue's depth (both leave the excluded pixels out)
        tissue = ~node.excluded
        np.testing.assert_array_equal(
            np.isnan(offline.depth_m[tissue]), np.isnan(node.depth[tissue])
        )
        np.testing.assert_allclose(
            offline.depth_m[tissue], node.depth[tissue], rtol=0, atol=1e-6, equal_nan=True
        )
        # the near corner keeps its depth in both (no percentile cleaning in either)
        assert np.isfinite(node.depth[tissue]).mean() > 0.99
