"""The heatmap overlay: viridis by the per-frame normalised magnitude, the frame where unknown."""

import numpy as np

from tadf_ros.geometry.colormap import VIRIDIS, heatmap_overlay, viridis_index


def test_the_overlay_blends_each_pixels_viridis_colour_and_leaves_unknown_pixels_alone():
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (48, 64, 3), np.uint8)
    magnitude = rng.random((48, 64)).astype(np.float32) * 7.0
    magnitude[10:20, 30:40] = np.nan
    overlay = heatmap_overlay(rgb, magnitude)
    colours = VIRIDIS[viridis_index(magnitude)].astype(np.float64)
    expected = np.clip(np.rint(0.4 * rgb + 0.6 * colours), 0, 255)
    known = np.isfinite(magnitude)
    assert np.abs(overlay[known].astype(int) - expected[known]).max() <= 1  # OpenCV's rounding
    np.testing.assert_array_equal(overlay[~known], rgb[~known])
    assert not (overlay == rgb).all()  # the overlay is drawn
    np.testing.assert_array_equal(heatmap_overlay(rgb, np.full((48, 64), np.nan, np.float32)), rgb)
