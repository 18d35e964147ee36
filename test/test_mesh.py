"""Depth-map meshes: noise and millimetre steps smoothed, holes and occlusion edges left open."""

import numpy as np

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.geometry.mesh import depth_mesh

CAMERA = CameraIntrinsics.pinhole(160, 128, 200.0, 200.0, 80.0, 64.0)


def test_a_noisy_plane_gives_a_smooth_mesh():
    noise = np.random.default_rng(0).normal(0.0, 0.001, (128, 160))
    vertices, faces = depth_mesh(np.full((128, 160), 0.05) + noise, CAMERA, stride=4)
    sampled_noise = float(np.sqrt((noise[::4, ::4] ** 2).mean()))
    residual = float(np.sqrt(((vertices[:, 2] - 0.05) ** 2).mean()))
    assert residual < 0.5 * sampled_noise
    assert len(faces) == 2 * 31 * 39  # every cell of the 32 x 40 vertex grid


def test_holes_stay_open_and_occlusion_edges_are_cut():
    depth = np.full((128, 160), 0.05)
    depth[:, 80:] = 0.08  # a step of 60 %: an occlusion edge
    depth[40:60, 20:40] = np.nan
    vertices, faces = depth_mesh(depth, CAMERA, stride=4)
    u = vertices[:, 0] / vertices[:, 2] * 200.0 + 80.0
    v = vertices[:, 1] / vertices[:, 2] * 200.0 + 64.0
    assert not ((u > 21) & (u < 39) & (v > 41) & (v < 59)).any()
    corners = vertices[faces][..., 2]
    assert (corners.max(axis=1) - corners.min(axis=1) < 0.01).all()
    assert np.isin(np.round(vertices[:, 2], 6), [0.05, 0.08]).all()  # no blur across the step


def test_depth_in_whole_millimetres_gives_a_mesh_without_terraces():
    true = 0.04 + 0.0001 * np.arange(160)[None].repeat(128, axis=0)  # a step every 10 px
    vertices, _ = depth_mesh(np.round(true * 1000) / 1000, CAMERA, stride=4)
    column = np.round(vertices[:, 0] / vertices[:, 2] * 200.0 + 80.0)
    residual = np.sqrt(((vertices[:, 2] - (0.04 + 0.0001 * column)) ** 2).mean())
    assert residual < 0.5 * 0.001 / np.sqrt(12)  # half the error of millimetre steps
