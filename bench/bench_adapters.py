"""Time numpy <-> message conversion: a 640 x 512 image, a 330k-point cloud, a 100k-vertex mesh.

Run: .venv/bin/python bench/bench_adapters.py
"""

from __future__ import annotations

import time

import numpy as np

from msg_adapters import (
    RCLPY,
    ROSBAGS,
    array_to_image,
    array_to_pointcloud,
    deserialize,
    image_to_array,
    mesh_from_marker_cdr,
    mesh_marker_cdr,
    pack_rgb,
    pointcloud_to_array,
    serialize,
)


def best_ms(function, repeats: int = 10) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1000 * min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (512, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.04, 0.12, (512, 640)).astype(np.float32)
    field = rng.normal(size=(512, 640, 2)).astype(np.float32)
    print('| conversion | ms |\n|---|---|')
    for name, array, encoding in (
        ('rgb8', rgb, 'rgb8'),
        ('32FC1', depth, '32FC1'),
        ('32FC2', field, '32FC2'),
    ):
        for flavour in (ROSBAGS, RCLPY):
            message = array_to_image(array, encoding, stamp_ns=1, frame_id='c', flavour=flavour)
            to_image = best_ms(
                lambda a=array, e=encoding, f=flavour: array_to_image(
                    a, e, stamp_ns=1, frame_id='c', flavour=f
                )
            )
            to_array = best_ms(lambda m=message: image_to_array(m))
            print(f'| 640x512 {name} -> Image ({flavour.name}) | {to_image:.2f} |')
            print(f'| Image ({flavour.name}) -> 640x512 {name} | {to_array:.3f} |')
        data = serialize(array_to_image(array, encoding, stamp_ns=1, frame_id='c'))
        from_cdr = best_ms(lambda d=data: image_to_array(deserialize(d, 'sensor_msgs/msg/Image')))
        print(f'| 640x512 {name} CDR -> array | {from_cdr:.3f} |')

    count = 330_000
    names = ['x', 'y', 'z', 'dx', 'dy', 'dz', 'magnitude', 'u0', 'v0', 'rgb']
    points = np.zeros(count, np.dtype([(n, '<f4') for n in names]))
    for name in names[:-1]:
        points[name] = rng.normal(size=count)
    points['rgb'] = pack_rgb(rng.integers(0, 256, (count, 3), dtype=np.uint8))
    cloud = array_to_pointcloud(points, stamp_ns=1, frame_id='c')
    cloud_cdr = serialize(cloud)
    print(
        f'| 330k points -> PointCloud2 | '
        f'{best_ms(lambda: array_to_pointcloud(points, stamp_ns=1, frame_id="c")):.2f} |'
    )
    to_cdr = best_ms(lambda: serialize(array_to_pointcloud(points, stamp_ns=1, frame_id='c')))
    print(f'| 330k points -> PointCloud2 CDR bytes | {to_cdr:.2f} |')
    print(f'| PointCloud2 -> 330k points | {best_ms(lambda: pointcloud_to_array(cloud)):.2f} |')
    from_cdr = best_ms(
        lambda: pointcloud_to_array(deserialize(cloud_cdr, 'sensor_msgs/msg/PointCloud2'))
    )
    print(f'| PointCloud2 CDR -> 330k points | {from_cdr:.2f} |')

    side = 317
    u, v = np.meshgrid(np.arange(side), np.arange(side))
    vertices = np.stack([u, v, np.zeros_like(u)], -1).reshape(-1, 3).astype(np.float64) * 1e-4
    index = (v[:-1, :-1] * side + u[:-1, :-1]).reshape(-1)
    faces = np.concatenate(
        [
            np.stack([index, index + 1, index + side], 1),
            np.stack([index + 1, index + side + 1, index + side], 1),
        ]
    )
    colors = rng.integers(0, 256, (len(vertices), 3), dtype=np.uint8)
    marker = mesh_marker_cdr(vertices, faces, colors, stamp_ns=1, frame_id='c')
    to_marker = best_ms(
        lambda: mesh_marker_cdr(vertices, faces, colors, stamp_ns=1, frame_id='c'), 5
    )
    print(
        f'| {len(vertices) // 1000}k-vertex mesh ({len(faces) // 1000}k triangles) -> Marker '
        f'CDR | {to_marker:.1f} |'
    )
    print(
        f'| Marker CDR -> mesh points/colours | '
        f'{best_ms(lambda: mesh_from_marker_cdr(marker)):.2f} |'
    )
    print(f'| (Marker CDR size: {len(marker) / 1e6:.1f} MB) | |')


if __name__ == '__main__':
    main()
