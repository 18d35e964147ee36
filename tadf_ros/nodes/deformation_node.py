"""`tadf-deformation`: trains TADF while frames stream in and publishes the 3D deformation."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tadf_ros import topics
from tadf_ros.deformation_outputs import mesh_cdr, points_cdr
from tadf_ros.direct import direct_deformation, reference_points
from tadf_ros.geometry import regular_query_grid
from tadf_ros.input_frame import InputError, InputFrame, decode
from tadf_ros.model import TADFConfig, Trainer
from tadf_ros.model.background import BackgroundSchedule, BackgroundTrainer
from tadf_ros.ros.health import OK, WARN
from tadf_ros.ros.inputs import SYNC_PARAMETERS
from tadf_ros.ros.node_main import spin_node
from tadf_ros.ros.parameters import ParameterSpec, declare
from tadf_ros.ros.qos import QOS_PARAMETERS, output_qos
from tadf_ros.ros.stream_node import StreamNode
from tadf_ros.stereo import StereoConfig, stereo_depth
from tadf_ros.visualise import MeshColouring, depth_mesh, export_ply

PARAMETERS = [
    ParameterSpec('points.stride_px', 8, 'spacing of the sampled reference points (px)', 1, 64),
    ParameterSpec('mesh.stride_px', 4, 'spacing of the depth-map mesh vertices (px)', 1, 64),
    ParameterSpec('mesh.sdf_resolution', 64, 'marching-cubes grid of the SDF mesh', 16, 256),
    ParameterSpec('mesh.refresh_iterations', 500, 'training iterations between SDF meshes '
                  '(0: never replace the depth-map mesh)', 0, 1000000),
    ParameterSpec('depth_source', 'topic', 'depth from depth/image, or from the stereo pair '
                  '(semi-global matching; baseline from right/camera_info)',
                  choices=('topic', 'stereo')),
    ParameterSpec('stereo.num_disparities', 64, 'SGBM disparity range (multiple of 16)', 16,
                  512),
    ParameterSpec('stereo.block_size', 5, 'SGBM block size (odd)', 1, 31),
    ParameterSpec('model.enabled', True, 'train the TADF model (false: direct estimate only)'),
    ParameterSpec('model.use_tracks', True, 'feed P̂_t to the deformation field (false: the '
                  'EndoSurf baseline)'),
    ParameterSpec('model.device', 'auto', 'torch device', choices=('auto', 'cpu', 'cuda')),
    ParameterSpec('model.config_file', '', 'model configuration YAML (empty: defaults)'),
    ParameterSpec('model.width', 64, 'width of the field MLPs', 8, 1024),
    ParameterSpec('model.rays_per_batch', 1024, 'rays per training iteration', 64, 65536),
    ParameterSpec('model.iterations_per_frame', 0, 'training iterations allowed per received '
                  'frame (0: train continuously)', 0, 100000),
    ParameterSpec('model.buffer_frames', 200, 'frames kept for training (reference always '
                  'kept; older frames replaced at random)', 2, 100000),
    ParameterSpec('model.takeover_iterations', 300, 'iterations after which the model replaces '
                  'the direct estimate', 1, 10000000),
    ParameterSpec('model.takeover_agreement_m', 0.001, 'besides the iterations, the model takes '
                  'over only once its median difference from the direct estimate (on points '
                  'both know) is below this (m)', 0.0, 1.0),
    ParameterSpec('model.torch_threads', 1, 'CPU threads for training (0: torch default)', 0,
                  256),
    ParameterSpec('model.training_nice', 10, 'niceness of the training thread (0..19), so that '
                  'inputs and outputs go first on a busy CPU', 0, 19),
    ParameterSpec('model.seed', 0, 'seed of the model and its sampling', 0, 2**31 - 1),
    ParameterSpec('alert_displacement_m', 0.005, 'diagnostics level WARN above this largest '
                  'displacement (m)', 0.0, 1.0, read_only=False),
    ParameterSpec('export.ply_dir', '', 'write each published mesh as PLY here (empty: off)'),
    ParameterSpec('checkpoint.save_path', '', 'checkpoint written on shutdown and by '
                  '~/save_checkpoint (empty: none on shutdown)'),
    ParameterSpec('checkpoint.resume_path', '', 'checkpoint to resume from (its reference is '
                  'kept)'),
    ParameterSpec('worker.queue_size', 4, 'frames waiting for the worker; the oldest is dropped '
                  '(and counted) beyond this', 1, 100),
    ParameterSpec('diagnostics_period_s', 1.0, 'period of /diagnostics (s)', 0.1, 60.0),
    *QOS_PARAMETERS,
    *SYNC_PARAMETERS,
]


@dataclass
class Reference:
    stamp_ns: int
    frame_id: str
    shape: tuple[int, int]
    uv: np.ndarray
    x_ref: np.ndarray
    depth_m: np.ndarray
    mesh: MeshColouring
    mesh_source: str = 'depth'


class DeformationNode(StreamNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__('tadf_deformation', **kwargs)
        self.values = values = declare(self, PARAMETERS)
        self.stereo = StereoConfig(values['stereo.num_disparities'], values['stereo.block_size'])
        self.config = self._model_config()
        if values['model.torch_threads'] > 0:
            import torch

            torch.set_num_threads(values['model.torch_threads'])
        self.reference: Reference | None = None
        self.background: BackgroundTrainer | None = None
        self._mesh_in_use: tuple | None = None
        self._last = {'source': 'none', 'max_displacement_m': 0.0, 'disagreement_m': float('nan')}
        self._model_trusted = False
        from std_srvs.srv import Trigger

        from msg_adapters.flavours import rclpy_class

        self._points = self.create_publisher(rclpy_class('sensor_msgs/msg/PointCloud2'),
                                             topics.DEFORMATION_POINTS, output_qos())
        self._mesh = self.create_publisher(rclpy_class('visualization_msgs/msg/Marker'),
                                           topics.DEFORMATION_MESH, output_qos())
        streams = ['image', 'camera_info', 'displacement', 'mask']
        streams += (['right_image', 'right_camera_info'] if values['depth_source'] == 'stereo'
                    else ['depth'])
        if values['checkpoint.resume_path']:
            self._resume(Path(values['checkpoint.resume_path']))
        self._start_streams(values, streams)
        self.create_service(Trigger, '~/save_checkpoint', self._save_service)
        self.get_logger().info(
            f'deformation from {self.inputs.topic("displacement")} with depth from '
            f'{values["depth_source"]}; model {"on " + str(self.config.trainer.device) if values["model.enabled"] else "off"}')  # noqa: E501

    # configuration -----------------------------------------------------------------------
    def _model_config(self) -> TADFConfig:
        values = self.values
        path = values['model.config_file']
        config = TADFConfig.from_yaml(path) if path else TADFConfig()
        config.deformation.use_tracks = bool(values['model.use_tracks'])
        for field_config in (config.deformation, config.sdf, config.radiance):
            field_config.width = int(values['model.width'])
        config.trainer.device = values['model.device']
        config.trainer.rays_per_batch = int(values['model.rays_per_batch'])
        config.trainer.max_frames = int(values['model.buffer_frames'])
        config.trainer.seed = int(values['model.seed'])
        return config

    def _schedule(self) -> BackgroundSchedule:
        values = self.values
        return BackgroundSchedule(iterations_per_frame=values['model.iterations_per_frame'],
                                  takeover_iterations=values['model.takeover_iterations'],
                                  mesh_every=values['mesh.refresh_iterations'],
                                  mesh_resolution=values['mesh.sdf_resolution'],
                                  nice=values['model.training_nice'])

    # reference ---------------------------------------------------------------------------
    def _start_reference(self, frame: InputFrame) -> None:
        self._stop_training()
        intrinsics = frame.intrinsics
        height, width = frame.shape
        uv = regular_query_grid(width, height, self.values['points.stride_px'])
        depth = frame.depth_m.copy()
        depth[frame.excluded] = np.nan
        x_ref = reference_points(uv, depth, intrinsics)
        vertices, faces = depth_mesh(depth, intrinsics, self.values['mesh.stride_px'])
        self.reference = Reference(frame.stamp_ns, frame.frame_id, frame.shape, uv, x_ref,
                                   depth, MeshColouring(vertices, faces, x_ref))
        self._mesh_in_use = None
        self._model_trusted = False
        if self.values['model.enabled']:
            config, depth_m, stamp_ns = self.config, frame.depth_m, frame.stamp_ns
            excluded = frame.excluded

            def make_trainer() -> Trainer:
                return Trainer.for_reference(config, intrinsics, depth_m, stamp_ns, excluded)

            self.background = BackgroundTrainer(make_trainer, self._schedule(), x_ref,
                                                self._training_failed)
        self.get_logger().info(f'new reference at {frame.stamp_ns / 1e9:.3f} s: '
                               f'{int(np.isfinite(x_ref).all(axis=1).sum())} of {len(uv)} '
                               'points have depth')

    def _resume(self, path: Path) -> None:
        if not path.exists():
            raise ValueError(f'checkpoint.resume_path {path} does not exist')
        trainer = Trainer.load(path, device=self.config.trainer.device)
        extras = trainer.extras
        if 'uv' not in extras:
            raise ValueError(f'{path} is not a deformation node checkpoint (no reference)')
        x_ref = np.asarray(extras['x_ref'])
        vertices, faces = np.asarray(extras['mesh_vertices']), np.asarray(extras['mesh_faces'])
        self.reference = Reference(int(extras['stamp_ns']), str(extras['frame_id']),
                                   tuple(extras['shape']), np.asarray(extras['uv']), x_ref,
                                   np.asarray(extras['depth_m']),
                                   MeshColouring(vertices, faces, x_ref),
                                   str(extras['mesh_source']))
        self.background = BackgroundTrainer(lambda: trainer, self._schedule(), x_ref,
                                            self._training_failed)
        if trainer.iteration >= self._schedule().takeover_iterations:
            self.background.query = trainer.query().frozen_copy()
        self.get_logger().info(f'resumed from {path} at iteration {trainer.iteration}')

    def _checkpoint_extras(self) -> dict:
        reference = self.reference
        return {'uv': reference.uv, 'x_ref': reference.x_ref, 'depth_m': reference.depth_m,
                'stamp_ns': reference.stamp_ns, 'frame_id': reference.frame_id,
                'shape': list(reference.shape), 'mesh_vertices': reference.mesh.vertices,
                'mesh_faces': reference.mesh.faces, 'mesh_source': reference.mesh_source}

    def save_checkpoint(self) -> str:
        path = self.values['checkpoint.save_path']
        if not path:
            raise ValueError('checkpoint.save_path is not set')
        if self.background is None or self.reference is None:
            raise ValueError('nothing to save yet (no reference frame)')
        if self.background.trainer is None:
            raise ValueError('the trainer is still being built')
        extras = self._checkpoint_extras()

        def write() -> None:
            self.background.trainer.save(path, extras=extras)

        if not self.background.run_between_steps(write, timeout=60):
            raise ValueError('the trainer did not pause to save within 60 s')
        return path

    def _stop_training(self) -> None:
        if self.background is not None:
            self.background.stop()
            self.background = None

    # callbacks ---------------------------------------------------------------------------
    def _save_service(self, request: Any, response: Any) -> Any:
        try:
            response.message = f'saved {self.save_checkpoint()}'
            response.success = True
        except ValueError as error:
            response.success, response.message = False, str(error)
        return response

    def _training_failed(self, error: Exception) -> None:
        self.get_logger().error(f'training stopped: {type(error).__name__}: {error}; '
                                'publishing the direct estimate')
        self.drops.drop('training_error', str(error))

    def _with_depth(self, frame: InputFrame) -> InputFrame:
        if self.values['depth_source'] != 'stereo':
            return frame
        if frame.right_intrinsics is None or frame.right_intrinsics.baseline_m <= 0:
            raise InputError('camera_info', 'right camera_info has no baseline (p[3] = 0)')
        depth = stereo_depth(frame.rgb, frame.right_rgb, frame.intrinsics,
                             frame.right_intrinsics.baseline_m, self.stereo)
        if not np.isfinite(depth[~frame.excluded]).any():
            raise InputError('depth_invalid', 'stereo matching found no valid depth')
        return replace(frame, depth_m=depth)

    def _process(self, item: tuple[int, dict, float]) -> None:
        stamp_ns, messages, arrival = item
        try:
            frame = self._with_depth(decode(messages))
        except InputError as error:
            self.drops.drop(error.cause, str(error))
            return
        if self._take_reset_request() or self.reference is None:
            try:
                self._start_reference(frame)
            except ValueError as error:
                self.drops.drop('reference_invalid', str(error))
                self.reference = None
                return
        reference = self.reference
        if frame.shape != reference.shape:
            self.drops.drop('size_mismatch', f'frame is {frame.shape[1]} x {frame.shape[0]}, '
                            f'the reference {reference.shape[1]} x {reference.shape[0]}')
            return
        delta, source = self._estimate(frame)
        self._refresh_mesh()
        self._points.publish(points_cdr(reference.uv, reference.x_ref, delta, stamp_ns,
                                        frame.frame_id))
        self._mesh.publish(mesh_cdr(reference.mesh, delta, stamp_ns, frame.frame_id))
        if self.values['export.ply_dir']:
            vertices, colours = reference.mesh.deformed(delta)
            export_ply(Path(self.values['export.ply_dir']) / f'mesh_{stamp_ns}.ply', vertices,
                       reference.mesh.faces, colours)
        magnitude = np.linalg.norm(delta, axis=1)
        self._last.update(source=source, max_displacement_m=float(np.nanmax(magnitude))
                          if np.isfinite(magnitude).any() else 0.0)
        self.output_rate.record(time.monotonic() - arrival)
        if self.background is not None:
            self.background.add_frame(frame.stamp_ns, frame.rgb, frame.depth_m, frame.excluded,
                                      frame.displacement)

    def _estimate(self, frame: InputFrame) -> tuple[np.ndarray, str]:
        """The direct estimate, until the model has trained enough and agrees with it."""
        reference = self.reference
        direct = direct_deformation(reference.uv, reference.x_ref, frame.displacement,
                                    frame.depth_m, frame.intrinsics, frame.excluded)
        query = self.background.query if self.background is not None else None
        if query is None:
            return direct, 'direct'
        model = query.deformation(reference.x_ref, frame.stamp_ns, frame.displacement)
        both = np.isfinite(direct).all(axis=1) & np.isfinite(model).all(axis=1)
        disagreement = (float(np.median(np.linalg.norm(model[both] - direct[both], axis=1)))
                        if both.any() else float('inf'))
        self._last['disagreement_m'] = disagreement
        if disagreement <= self.values['model.takeover_agreement_m']:
            self._model_trusted = True
        return (model, 'model') if self._model_trusted else (direct, 'direct')

    def _refresh_mesh(self) -> None:
        mesh = self.background.mesh if self.background is not None else None
        if mesh is not None and mesh is not self._mesh_in_use:
            self._mesh_in_use = mesh
            self.reference.mesh = MeshColouring(mesh[0], mesh[1], self.reference.x_ref)
            self.reference.mesh_source = 'sdf'

    def _diagnose(self) -> None:
        background = self.background
        trainer = background.trainer if background is not None else None
        maximum = self._last['max_displacement_m']
        alert = float(self.get_parameter('alert_displacement_m').value)
        level, message = OK, f'estimate from {self._last["source"]}'
        if self.reference is None:
            level, message = WARN, 'waiting for synchronised input'
        elif alert > 0 and maximum > alert:
            level, message = WARN, (f'displacement {maximum * 1e3:.1f} mm above the alert of '
                                    f'{alert * 1e3:.1f} mm')
        self._publish_status('deformation', level, message, {
            'estimate_source': self._last['source'],
            'max_displacement_mm': f'{maximum * 1e3:.2f}',
            'model_direct_difference_mm': f'{self._last["disagreement_m"] * 1e3:.2f}',
            'model_iterations': trainer.iteration if trainer else 0,
            'training_iterations_per_s': f'{background.iterations_per_second:.2f}'
            if background else '0',
            'loss': f'{trainer.last_losses.get("total", float("nan")):.5f}' if trainer else '',
            'buffer_fill': f'{trainer.frame_count}/{trainer.config.trainer.max_frames}'
            if trainer else '0',
            'mesh_source': self.reference.mesh_source if self.reference else ''})

    def close(self) -> None:
        super().close()
        if self.values['checkpoint.save_path'] and self.background is not None:
            try:
                self.save_checkpoint()
                self.get_logger().info(f'saved {self.values["checkpoint.save_path"]}')
            except ValueError as error:
                self.get_logger().error(f'checkpoint not saved: {error}')
        self._stop_training()


def main() -> None:
    sys.exit(spin_node(DeformationNode))
