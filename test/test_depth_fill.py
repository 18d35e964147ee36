import numpy as np
import pytest

from tadf_ros.errors import ConfigError
from tadf_ros.geometry.depth_fill import fill_depth_holes


def _sloped_plane(height=64, width=96):
    rows, columns = np.mgrid[0:height, 0:width]
    return (0.04 + 0.0001 * columns + 0.00005 * rows).astype(np.float32)


def test_small_holes_are_filled_from_their_rim_and_wide_regions_stay_invalid():
    truth = _sloped_plane()
    depth = truth.copy()
    rows, columns = np.mgrid[0:64, 0:96]
    highlight = (rows - 30) ** 2 + (columns - 60) ** 2 <= 4**2
    depth[highlight] = np.nan
    depth[10, 70] = 0.0  # 16UC1 style invalid pixel
    depth[:, :20] = np.nan  # a border that no measurement reaches
    filled = fill_depth_holes(depth, 6.0)
    assert np.isfinite(filled[highlight]).all()
    assert np.abs(filled[highlight] - truth[highlight]).max() < 2e-4
    assert abs(filled[10, 70] - truth[10, 70]) < 2e-4
    assert np.isnan(filled[:, :20]).all()
    measured = np.isfinite(depth) & (depth > 0)
    assert np.array_equal(filled[measured], depth[measured])
    assert np.isnan(fill_depth_holes(depth, 3.0)[highlight]).any()  # radius 4 > 3: left alone
    assert np.array_equal(fill_depth_holes(depth, 0.0), depth, equal_nan=True)


def test_instrument_pixels_are_neither_filled_nor_used_to_fill():
    truth = _sloped_plane()
    depth = truth.copy()
    tool = np.zeros(depth.shape, bool)
    tool[20:40, 40:50] = True
    depth[tool] = 0.01  # the instrument, much nearer than the tissue
    depth[28:32, 50:54] = np.nan  # a hole on tissue beside it
    depth[25, 45] = np.nan  # a hole on the instrument
    filled = fill_depth_holes(depth, 6.0, excluded=tool)
    # from one side only, so within a slope's worth (1 mm), not pulled 30 mm to the instrument
    assert np.abs(filled[28:32, 50:54] - truth[28:32, 50:54]).max() < 1e-3
    assert np.isnan(filled[25, 45])
    with pytest.raises(ConfigError, match='max_hole_px'):
        fill_depth_holes(depth, -1.0)
