"""Core data types and SE(3) helpers.

Poses are 4x4 float64 ``world_T_sensor`` arrays everywhere; metres and radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from locnet.errors import InputError
from locnet.index import Rerank


class DataError(InputError):
    """Bad input: names the file (and frame) and what is wrong with it."""


@dataclass
class Frame:
    """One LiDAR scan in the sensor frame.

    points: (N, 3) float64; intensity: (N,) float32 or None; ring: (N,) int16 or None
    (0 = top beam); times: (N,) float64 seconds relative to ``stamp`` or None.
    """

    points: np.ndarray
    stamp: float
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    times: np.ndarray | None = None
    source: str = ""

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def subset(self, mask: np.ndarray) -> Frame:
        """The same frame restricted to ``mask`` (boolean or index array)."""
        pick = lambda a: None if a is None else a[mask]  # noqa: E731
        return Frame(
            self.points[mask], self.stamp, pick(self.intensity), pick(self.ring), pick(self.times), self.source
        )


class Fingerprinter(Protocol):
    """A global descriptor of one scan (``locnet.inference.load_fingerprinter`` makes them)."""

    method: str
    weights_sha256: str | None  # None: a method without weights
    suggested_threshold: float | None  # a calibrated loop-candidate distance (None: none)
    rerank: Rerank | None  # how an index ranks its fingerprints (None: Euclidean distance)

    def __call__(self, frame: Frame) -> np.ndarray: ...


@dataclass
class Keyframe:
    id: int
    frame_index: int
    stamp: float
    pose: np.ndarray  # world_T_sensor at creation (odometry), updated after optimization
    fingerprint: np.ndarray
    submap: np.ndarray  # (M, 3) float64 in the keyframe's own frame
    normals: np.ndarray | None = None  # (M, 3) unit normals of the submap's points, float16 (None: not estimated)
    deskew_error_deg: float = 0.0  # the largest deskew error of the submap's scans (``Odometry.deskew_error_deg``)


@dataclass
class LoopCandidate:
    query: int  # keyframe id
    match: int  # keyframe id
    fingerprint_distance: float


@dataclass
class LoopClosure:
    query: int
    match: int
    fingerprint_distance: float
    match_T_query: np.ndarray
    fitness: float
    rmse: float
    accepted: bool
    reason: str = ""
    extra: dict = field(default_factory=dict)


# --- SE(3) helpers on 4x4 arrays -------------------------------------------------------------


def se3(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (or a stack of them)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ t[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    # einsum, not matmul: OpenBLAS threads on a (N,3)x(3,3) product cost ~30x on a busy 2-core machine.
    return np.einsum("ij,nj->ni", T[:3, :3], points) + T[:3, 3]


def yaw_of(T: np.ndarray) -> float | np.ndarray:
    """Heading (rotation about z) of a pose or a stack of poses, radians."""
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def se2_to_se3(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix, radians, in [0, pi]."""
    return float(np.linalg.norm(Rotation.from_matrix(R).as_rotvec()))


def heading_error(A: np.ndarray, B: np.ndarray) -> float:
    """Difference of the headings (yaw about the world z) of two poses, radians, in [0, pi]: the paper's heading
    error (Sec. IV-D), which leaves out pitch and roll."""
    difference = yaw_of(B) - yaw_of(A)
    return float(abs(np.arctan2(np.sin(difference), np.cos(difference))))


def pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (rad) of inv(A) @ B."""
    D = inv(A) @ B
    return float(np.linalg.norm(D[:3, 3])), rotation_angle(D[:3, :3])
