import cv2
import numpy as np
import pytest

from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.errors import ConfigError
from tadf_ros.tracking.instruments import InstrumentDetector, detects


def test_finds_the_real_instrument_and_leaves_the_tissue(hamlyn_invivo):
    rgb = EndoNerfSequence(hamlyn_invivo).frame(0).rgb
    excluded = InstrumentDetector().excluded(rgb)
    assert excluded[190:240, 20:60].mean() > 0.95  # the large instrument, lower left
    assert excluded[120:200, 150:250].mean() < 0.1  # tissue in the middle
    assert 0.05 < excluded.mean() < 0.25


def test_finds_the_phantom_tool_where_its_mask_is(small_phantom):
    sequence = EndoNerfSequence(small_phantom)
    frame = max(sequence, key=lambda f: f.excluded.sum())
    excluded = InstrumentDetector().excluded(frame.rgb)
    assert frame.excluded.mean() > 0.01
    assert excluded[frame.excluded].mean() > 0.9 and excluded[~frame.excluded].mean() < 0.05


def test_modes_and_bad_values():
    assert detects('when_no_mask', has_mask=False) and not detects('when_no_mask', has_mask=True)
    assert detects('always', has_mask=True) and not detects('never', has_mask=False)
    with pytest.raises(ConfigError, match='one of'):
        detects('sometimes', has_mask=False)
    with pytest.raises(ConfigError, match='max_saturation'):
        InstrumentDetector(max_saturation=1.5)
    grey = cv2.cvtColor(np.full((8, 8), 128, np.uint8), cv2.COLOR_GRAY2RGB)
    assert InstrumentDetector().excluded(grey).all()
