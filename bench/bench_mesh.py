"""Size and rate of deformation/mesh for visualisers: the full depth-map mesh of a 640 x 512
phantom frame at the default stride against mesh.max_triangles, and what mesh.publish_rate_hz
makes of it.

Run: .venv/bin/python bench/bench_mesh.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from msg_adapters import mesh_marker_cdr
from tadf_ros.data.endonerf import EndoNerfSequence
from tadf_ros.data.phantom import write_phantom
from tadf_ros.data.phantom_scene import PhantomConfig
from tadf_ros.geometry.mesh import MeshColouring, decimated, depth_mesh
from tadf_ros.geometry.pinhole import regular_query_grid
from tadf_ros.nodes.deformation_node import PARAMETERS

DEFAULTS = {spec.name: spec.default for spec in PARAMETERS}
INPUT_HZ = 15.0


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        sequence = EndoNerfSequence(
            write_phantom(
                Path(folder) / 'seq', PhantomConfig(frames=2, width=640, height=512, seed=0)
            ),
        )
        frame = sequence.frame(0)
    depth = frame.depth_m.astype(np.float64)
    depth[frame.excluded] = np.nan
    vertices, faces = depth_mesh(depth, sequence.intrinsics, DEFAULTS['mesh.stride_px'])
    uv = regular_query_grid(640, 512, DEFAULTS['points.stride_px'])
    x_ref = vertices[:: max(len(vertices) // len(uv), 1)][: len(uv)]
    delta = np.full((len(x_ref), 3), 1e-3)
    rate = DEFAULTS['mesh.publish_rate_hz']
    print(
        f'640 x 512, mesh.stride_px {DEFAULTS["mesh.stride_px"]}, inputs at {INPUT_HZ:.0f} Hz, '
        f'mesh.publish_rate_hz {rate}'
    )
    print('| mesh | triangles | Marker | decimation | at 15 Hz | at the publish rate |')
    print('|---|---|---|---|---|---|')
    for limit in (None, DEFAULTS['mesh.max_triangles'], 5000):
        started = time.perf_counter()
        small_vertices, small_faces = (
            (vertices, faces) if limit is None else decimated(vertices, faces, limit)
        )
        seconds = time.perf_counter() - started
        mesh = MeshColouring(small_vertices, small_faces, x_ref)
        deformed, colours = mesh.deformed(delta)
        size = len(mesh_marker_cdr(deformed, small_faces, colours, stamp_ns=1, frame_id='c'))
        name = 'full' if limit is None else f'max_triangles {limit}'
        print(
            f'| {name} | {len(small_faces)} | {size / 1e6:.2f} MB | '
            f'{"-" if limit is None else f"{seconds * 1e3:.0f} ms"} | '
            f'{size * INPUT_HZ / 1e6:.1f} MB/s | {size * min(rate, INPUT_HZ) / 1e6:.1f} MB/s |'
        )


if __name__ == '__main__':
    main()
