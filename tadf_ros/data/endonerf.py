"""EndoNeRF-format sequences: reading images, depth (mm -> m), tool masks and intrinsics."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from tadf_ros.camera import CameraIntrinsics
from tadf_ros.errors import SequenceError

_FRAME_KEY = re.compile(r'(\d+)(?:\.(?:color|depth|mask))?\.png$', re.IGNORECASE)
CALIBRATION_KEYS = ('fx', 'fy', 'cx', 'cy')
# (T, 4, 4) float: the left camera optical frame's pose in a fixed frame per frame (optional)
CAMERA_POSES = 'camera_poses.npy'


@dataclass(frozen=True)
class Frame:
    index: int
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 metres, NaN where invalid
    excluded: np.ndarray  # (H, W) bool, True = not tissue (masks/ 255: a tool); none without masks/
    right_rgb: np.ndarray | None = None
    camera_pose: np.ndarray | None = None  # (4, 4) fixed frame <- camera, with camera_poses.npy
    # (H, W) float32 m: the stated error of depth_m where it was matched from right/
    depth_error_m: np.ndarray | None = None


def _read_camera_poses(root: Path, frames: int) -> np.ndarray | None:
    path = root / CAMERA_POSES
    if not path.exists():
        return None
    poses = np.load(path, allow_pickle=False)
    if poses.shape != (frames, 4, 4) or not np.isfinite(poses).all():
        raise SequenceError(
            f'{path} must hold {frames} finite 4 x 4 poses, has shape {poses.shape}'
        )
    return poses.astype(np.float64)


def _frame_files(folder: Path) -> dict[int, Path]:
    if not folder.is_dir():
        raise SequenceError(f'missing folder {folder}')
    files: dict[int, Path] = {}
    for path in folder.iterdir():
        match = _FRAME_KEY.search(path.name)
        if match is None:
            continue
        key = int(match.group(1))
        if key in files:
            raise SequenceError(
                f'two files for frame {key} in {folder}: {files[key].name}, {path.name}'
            )
        files[key] = path
    if not files:
        raise SequenceError(f'no PNG frames in {folder}')
    return dict(sorted(files.items()))


def _check_same_frames(reference: dict[int, Path], other: dict[int, Path], folder: Path) -> None:
    missing = sorted(set(reference) - set(other))
    extra = sorted(set(other) - set(reference))
    if missing:
        raise SequenceError(
            f'{folder} lacks the file for frame {missing[0]} (image {reference[missing[0]]})'
        )
    if extra:
        raise SequenceError(f'{folder} has {other[extra[0]]} with no matching image')


def read_png(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise SequenceError(f'cannot read image {path}')
    return image


def _read_intrinsics(root: Path, width: int, height: int) -> CameraIntrinsics:
    calibration = root / 'calibration.yaml'
    if calibration.exists():
        values = yaml.safe_load(calibration.read_text()) or {}
        missing = [key for key in CALIBRATION_KEYS if key not in values]
        if missing:
            raise SequenceError(f'{calibration} lacks {", ".join(missing)}')
        return CameraIntrinsics.pinhole(
            width, height, *(float(values[k]) for k in CALIBRATION_KEYS)
        )
    poses_path = root / 'poses_bounds.npy'
    if not poses_path.exists():
        raise SequenceError(f'missing {poses_path} (or calibration.yaml) for the intrinsics')
    poses = np.load(poses_path)
    if poses.ndim != 2 or poses.shape[1] != 17:
        raise SequenceError(f'{poses_path} must be N x 17, is {poses.shape}')
    pose_height, pose_width, focal = poses[0, :15].reshape(3, 5)[:, 4]
    if (int(round(pose_height)), int(round(pose_width))) != (height, width):
        raise SequenceError(
            f'{poses_path} says {pose_width:.0f} x {pose_height:.0f}, images are {width} x {height}'
        )
    return CameraIntrinsics.pinhole(width, height, focal, focal, (width - 1) / 2, (height - 1) / 2)


def _read_baseline(root: Path) -> float:
    calibration = root / 'calibration.yaml'
    if not calibration.exists():
        return 0.0
    return float((yaml.safe_load(calibration.read_text()) or {}).get('baseline_m', 0.0))


class EndoNerfSequence:
    """An EndoNeRF-format folder; frames are read lazily, in numeric order of their names."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise SequenceError(f'{self.root} is not a folder')
        self._images = _frame_files(self.root / 'images')
        self._depths = _frame_files(self.root / 'depth')
        _check_same_frames(self._images, self._depths, self.root / 'depth')
        self._masks = self._optional_frames('masks')
        self._rights = self._optional_frames('right')
        self.keys = list(self._images)
        first = read_png(next(iter(self._images.values())))
        self.height, self.width = first.shape[:2]
        self.intrinsics = _read_intrinsics(self.root, self.width, self.height)
        self.baseline_m = _read_baseline(self.root)
        self.camera_poses = _read_camera_poses(self.root, len(self.keys))

    def _optional_frames(self, name: str) -> dict[int, Path] | None:
        folder = self.root / name
        if not folder.is_dir():
            return None
        files = _frame_files(folder)
        _check_same_frames(self._images, files, folder)
        return files

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def has_masks(self) -> bool:
        """Whether the sequence has tool masks (without `masks/` nothing is excluded)."""
        return self._masks is not None

    @property
    def has_right(self) -> bool:
        return self._rights is not None

    @property
    def right_intrinsics(self) -> CameraIntrinsics:
        i = self.intrinsics
        return CameraIntrinsics.pinhole(i.width, i.height, i.fx, i.fy, i.cx, i.cy, self.baseline_m)

    def _checked(self, image: np.ndarray, path: Path) -> np.ndarray:
        if image.shape[:2] != (self.height, self.width):
            raise SequenceError(
                f'{path} is {image.shape[1]} x {image.shape[0]}, the sequence '
                f'is {self.width} x {self.height}'
            )
        return image

    def _rgb(self, path: Path) -> np.ndarray:
        return cv2.cvtColor(
            self._checked(read_png(path, cv2.IMREAD_COLOR), path), cv2.COLOR_BGR2RGB
        )

    def _excluded(self, key: int) -> np.ndarray:
        if self._masks is None:
            return np.zeros((self.height, self.width), bool)
        path = self._masks[key]
        return self._checked(read_png(path, cv2.IMREAD_GRAYSCALE), path) >= 128

    def frame(self, position: int) -> Frame:
        key = self.keys[position]
        rgb = self._rgb(self._images[key])
        depth_path = self._depths[key]
        depth_raw = self._checked(read_png(depth_path), depth_path)
        if depth_raw.ndim == 3:
            depth_raw = depth_raw[:, :, 0]
        excluded = self._excluded(key)
        depth_m = depth_raw.astype(np.float32) / 1000.0
        depth_m[depth_raw == 0] = np.nan
        right = self._rgb(self._rights[key]) if self._rights is not None else None
        pose = self.camera_poses[position] if self.camera_poses is not None else None
        return Frame(
            index=position,
            rgb=rgb,
            depth_m=depth_m,
            excluded=excluded,
            right_rgb=right,
            camera_pose=pose,
        )

    def __iter__(self) -> Iterator[Frame]:
        for position in range(len(self)):
            yield self.frame(position)
