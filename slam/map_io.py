"""The versioned prior map: a folder written atomically, read back with checks.

Layout (``MAP_FORMAT_VERSION`` 3), every file listed with its sha256 in ``manifest.json``:

- ``manifest.json``   format version, config, fingerprint method and weights sha256, units "m",
                      frames "world_T_lidar", creation info, the sessions (drive logs, in the order they
                      joined the map: input, frame range, frames, keyframes, time), map quality
                      (``slam.map_quality``), the regions where a later session changed the map
                      (``slam.map_changes``; multi-session maps), file checksums (written last)
- ``graph.g2o``       the optimized pose graph (keyframe nodes, odometry and loop edges; one odometry chain per
                      session, sessions tied by loops)
- ``keyframes.npz``   ids (K,), poses (K,4,4) optimized world_T_lidar, stamps (K,), frames (K,) input frame indices
                      (of the keyframe's own session), sessions (K,) the session of each keyframe (version 3),
                      deskew_errors (K,) each submap's ``Keyframe.deskew_error_deg`` (maps without it: 0)
- ``fingerprints.npy``  (K, d) float32, row i belongs to keyframe i; memory-mapped when read, like the submaps:
  an index copies the values it searches, and a re-ranked one (``locnet++rerank``'s Scan Context grids, 4.8 kB a
  keyframe) reads only the rows of each query's shortlist
- ``submaps/points.npy`` (M, 3) float32, every keyframe's local cloud in its own frame, concatenated;
  ``submaps/offsets.npy`` (K+1,) int64: keyframe i owns rows offsets[i]:offsets[i+1];
  ``submaps/normals.npy`` (M, 3) float16, the unit normal of each point (version 2; version 1 maps have
  none and are still read: their normals are estimated when needed)
- ``map.ply``         voxelized global cloud (open3d); where a later session changed the map, as it saw it
- ``poses_kitti.txt``, ``poses_tum.txt``  one optimized pose per input frame of session 0
- ``sessions/K/poses_kitti.txt``, ``sessions/K/poses_tum.txt``  the same for session K (version 3)
- ``loops.csv``, ``loops_rejected.csv``   verified loop closures (accepted / rejected), with the session of each end
- ``config.yaml``     the full pipeline config of the run

Versions 1 and 2 are single-session maps and still load: every keyframe belongs to session 0.

The folder is built under a temporary name in the same parent and renamed into place only when
complete, so an interrupted run never leaves a half map that looks whole, and an existing map at the
same path stays intact until its replacement is complete.
"""

from __future__ import annotations

import csv
import hashlib
import json
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import open3d as o3d

from slam import __version__
from slam.atomic import atomic_folder
from slam.config import PipelineConfig, save_config
from slam.geometry import point_cloud, voxel_centroids
from slam.trajectory_io import read_kitti_poses, write_trajectory
from slam.types import DataError, Keyframe, LoopClosure, inv, se2_to_se3, transform_points, yaw_of

MAP_FORMAT_VERSION = 3
READABLE_FORMAT_VERSIONS = (1, 2, 3)
MAP_FORMAT_NAME = "locnet-slam-prior-map"
MANIFEST = "manifest.json"
LOOP_FIELDS = [
    "query_frame", "match_frame", "query_keyframe", "match_keyframe",
    "fingerprint_distance", "fitness", "rmse", "tx", "ty", "tz", "yaw_deg", "reason", "query_session", "match_session",
]  # fmt: skip
_INT_LOOP_FIELDS = {"query_frame", "match_frame", "query_keyframe", "match_keyframe", "query_session", "match_session"}


class MapError(DataError):
    """A prior map that cannot be read or written: names the folder/file and what is wrong."""


class G2oWriter(Protocol):
    def save_g2o(self, path: Path) -> None: ...


@dataclass
class Session:
    """One drive of a map: its manifest entry (input path and format, frame range, skipped frames, time, seconds)
    and one pose per input frame in the map frame (a NaN stamp: a frame skipped as bad input)."""

    info: dict
    poses: np.ndarray  # (N, 4, 4)
    stamps: np.ndarray  # (N,)


@dataclass
class PriorMap:
    path: Path
    manifest: dict
    keyframe_ids: np.ndarray  # (K,) int64
    keyframe_poses: np.ndarray  # (K, 4, 4) optimized world_T_lidar
    keyframe_stamps: np.ndarray  # (K,) seconds
    keyframe_frames: np.ndarray  # (K,) input frame indices
    fingerprints: np.ndarray  # (K, d) float32
    map_cloud: np.ndarray  # (M, 3) float64, world frame
    loops: list[dict]  # accepted loops, LOOP_FIELDS as typed values
    fingerprint_method: str
    weights_sha256: str | None
    keyframe_sessions: np.ndarray | None = None  # (K,) int64 session of each keyframe (None: all session 0)
    keyframe_deskew_errors: np.ndarray | None = None  # (K,) deg, ``Keyframe.deskew_error_deg`` (None: all 0)
    _submap_points: np.ndarray = field(repr=False, default=None)  # memory-mapped (S, 3) float32
    _submap_offsets: np.ndarray = field(repr=False, default=None)
    _submap_normals: np.ndarray | None = field(repr=False, default=None)  # memory-mapped (S, 3) float16

    def __post_init__(self):
        if self.keyframe_sessions is None:
            self.keyframe_sessions = np.zeros(len(self.keyframe_ids), dtype=np.int64)
        if self.keyframe_deskew_errors is None:
            self.keyframe_deskew_errors = np.zeros(len(self.keyframe_ids))

    def __len__(self) -> int:
        return len(self.keyframe_ids)

    @property
    def sessions(self) -> list[dict]:
        """The manifest entry of each session, in join order (a version 1 or 2 map: its one mapping run)."""
        if "sessions" in self.manifest:
            return self.manifest["sessions"]
        created, counts = self.manifest.get("created", {}), self.manifest.get("counts", {})
        time_entry = {"time": created["time"]} if "time" in created else {}
        return [{**session_info(created), **time_entry, "frames": counts.get("frames"), "keyframes": len(self)}]

    def session_poses(self, k: int) -> np.ndarray:
        """Session ``k``'s optimized pose of each input frame (N, 4, 4), map frame."""
        return read_kitti_poses(self._session_file(k, "poses_kitti.txt"))

    def session_stamps(self, k: int) -> np.ndarray:
        """Session ``k``'s stamp of each input frame (N,), NaN for the frames skipped as bad input."""
        poses = self.session_poses(k)
        stamped = np.ones(len(poses), bool)
        stamped[np.asarray(self.sessions[k].get("skipped_frames", []), dtype=int)] = False
        rows = np.atleast_2d(np.loadtxt(self._session_file(k, "poses_tum.txt")))
        if len(rows) != stamped.sum():
            raise MapError(f"{self.path}: session {k} has {len(rows)} TUM poses for {stamped.sum()} unskipped frames")
        stamps = np.full(len(poses), np.nan)
        stamps[stamped] = rows[:, 0]
        return stamps

    def _session_file(self, k: int, name: str) -> Path:
        if not 0 <= k < len(self.sessions):
            raise IndexError(f"{self.path}: session {k} out of range (map has {len(self.sessions)} sessions)")
        nested = self.path / "sessions" / str(k) / name
        return nested if nested.is_file() or k > 0 else self.path / name  # versions 1 and 2: the top-level files

    def keyframe(self, i: int) -> Keyframe:
        """Keyframe ``i`` with its submap and normals in memory (id: its row)."""
        normals = self.submap_normals(i)
        return Keyframe(
            i, int(self.keyframe_frames[i]), float(self.keyframe_stamps[i]), self.keyframe_poses[i].copy(),
            np.asarray(self.fingerprints[i]), self.submap(i), None if normals is None else normals.astype(np.float16),
            float(self.keyframe_deskew_errors[i]),
        )  # fmt: skip

    def submap(self, i: int) -> np.ndarray:
        """Keyframe ``i``'s local cloud (n, 3) float64 in its own frame."""
        return np.asarray(self._submap_points[self._submap_rows(i)], dtype=np.float64)

    def submap_normals(self, i: int) -> np.ndarray | None:
        """The unit normals (n, 3) float64 of ``submap(i)``'s points, or None (a version 1 map has none)."""
        if self._submap_normals is None:
            return None
        normals = np.asarray(self._submap_normals[self._submap_rows(i)], dtype=np.float64)
        return normals / np.linalg.norm(normals, axis=1, keepdims=True)  # float16 rounding

    def _submap_rows(self, i: int) -> slice:
        if not 0 <= i < len(self):
            raise IndexError(f"{self.path}: keyframe {i} out of range (map has {len(self)} keyframes)")
        return slice(self._submap_offsets[i], self._submap_offsets[i + 1])

    @property
    def frame_poses(self) -> np.ndarray:
        """One optimized pose per input frame of session 0 (N, 4, 4), from poses_kitti.txt."""
        return read_kitti_poses(self.path / "poses_kitti.txt")


# --- building blocks -------------------------------------------------------------------------------------


def build_map_cloud(poses: np.ndarray, submaps: Sequence[np.ndarray], voxel: float) -> np.ndarray:
    """Submaps placed at their (optimized) poses, merged and voxelized (voxel centroids)."""
    cloud, pending, pending_points = o3d.geometry.PointCloud(), [], 0
    for pose, submap in zip(poses, submaps):
        pending.append(transform_points(pose, np.asarray(submap, float)))
        pending_points += len(pending[-1])
        # Voxelized whenever the pending points outnumber the map so far: memory stays bounded by the map's
        # extent, and the work stays linear in the keyframes (voxelizing after every submap was quadratic:
        # 28 s of a 157 s run for 407 keyframes).
        if pending_points > max(len(cloud.points), _MIN_MERGE_POINTS):
            cloud = _merge(cloud, pending, voxel)
            pending, pending_points = [], 0
    return np.asarray(_merge(cloud, pending, voxel).points)


_MIN_MERGE_POINTS = 1_000_000


def _merge(cloud: o3d.geometry.PointCloud, parts: list[np.ndarray], voxel: float) -> o3d.geometry.PointCloud:
    if not parts:
        return cloud
    return voxel_centroids(cloud + point_cloud(np.vstack(parts)), voxel)


def frame_poses_from_keyframes(
    odometry_poses: np.ndarray,
    keyframe_frames: np.ndarray,
    keyframe_odometry: np.ndarray,
    keyframe_optimized: np.ndarray,
    map_frame: bool = False,
) -> np.ndarray:
    """Re-anchor each frame's odometry pose to the optimized keyframe before it.

    Frames before the first keyframe keep their odometry pose; the result is then expressed relative to
    the first frame so that frame 0 is at the identity. ``map_frame``: the result stays in the keyframes' frame
    (a later session in a map's frame) and frames before the first keyframe follow that keyframe.
    """
    out = odometry_poses.copy()
    owner = np.searchsorted(keyframe_frames, np.arange(len(odometry_poses)), side="right") - 1
    if map_frame:
        owner = np.maximum(owner, 0)
    valid = owner >= 0
    k = owner[valid]
    correction = keyframe_optimized[k] @ inv(keyframe_odometry[k])
    out[valid] = correction @ odometry_poses[valid]
    return out if map_frame else inv(out[0]) @ out


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _loop_rows(loops: Sequence[LoopClosure], keyframe_frames: np.ndarray, keyframe_sessions: np.ndarray) -> list[dict]:
    return [
        {
            "query_frame": int(keyframe_frames[lc.query]),
            "match_frame": int(keyframe_frames[lc.match]),
            "query_keyframe": lc.query,
            "match_keyframe": lc.match,
            "fingerprint_distance": f"{lc.fingerprint_distance:.6f}",
            "fitness": f"{lc.fitness:.4f}",
            "rmse": f"{lc.rmse:.4f}",
            "tx": f"{lc.match_T_query[0, 3]:.4f}",
            "ty": f"{lc.match_T_query[1, 3]:.4f}",
            "tz": f"{lc.match_T_query[2, 3]:.4f}",
            "yaw_deg": f"{np.degrees(yaw_of(lc.match_T_query)):.3f}",
            "reason": lc.reason,
            "query_session": int(keyframe_sessions[lc.query]),
            "match_session": int(keyframe_sessions[lc.match]),
        }
        for lc in loops
    ]


def loop_from_row(row: dict, match_T_query: np.ndarray | None = None) -> LoopClosure:
    """A loop read from loops.csv (``_read_loops``); ``match_T_query`` default: the row's x, y, z and yaw."""
    if match_T_query is None:
        match_T_query = se2_to_se3(row["tx"], row["ty"], np.radians(row["yaw_deg"]), row["tz"])
    return LoopClosure(
        row["query_keyframe"], row["match_keyframe"], row["fingerprint_distance"], match_T_query, row["fitness"],
        row["rmse"], row["reason"] == "accepted", row["reason"],
    )  # fmt: skip


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=LOOP_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _read_loops(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return [
            {k: (int(v) if k in _INT_LOOP_FIELDS else v if k == "reason" else float(v)) for k, v in row.items()}
            for row in csv.DictReader(handle)
        ]


def check_target(path: Path, overwrite: bool) -> None:
    """Raise MapError unless a map may be written at ``path`` (absent, empty, or a map with ``overwrite``)."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise MapError(f"{path}: exists and is not a folder; refusing to replace it with a map")
    if (path / MANIFEST).is_file():
        if not overwrite:
            raise MapError(f"{path}: a prior map already exists there (use --overwrite to replace it)")
    elif any(path.iterdir()):
        raise MapError(f"{path}: exists and is not a prior map (no {MANIFEST}); refusing to overwrite it")


# --- save / load -----------------------------------------------------------------------------------------


def save_prior_map(
    path: Path | str,
    *,
    keyframes: Sequence[Keyframe],
    graph: G2oWriter,
    loops: Sequence[LoopClosure],
    config: PipelineConfig,
    fingerprint_method: str,
    weights_sha256: str | None,
    frame_poses: np.ndarray | None = None,
    frame_stamps: np.ndarray | None = None,
    sessions: Sequence[Session] | None = None,
    keyframe_sessions: np.ndarray | None = None,
    map_cloud: np.ndarray | None = None,
    creation: dict | None = None,
    quality: dict | None = None,
    changes: dict | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the prior map folder atomically; returns its path.

    ``keyframes`` carry optimized poses, ids 0..K-1 in order; ``loops`` name them by id. One session:
    ``frame_poses`` (N,4,4) / ``frame_stamps`` (N,) hold one optimized pose per input frame (a NaN stamp: a skipped
    frame, left out of poses_tum.txt), and its manifest entry is ``creation``'s input path, frame range, skipped
    frames and seconds. Several: ``sessions`` in join order and ``keyframe_sessions`` (K,) the session of each
    keyframe. ``map_cloud`` defaults to the submaps merged at ``config.map.map_voxel``; ``creation`` adds to the
    manifest's creation info (input path, frame range, ...). ``quality``: the manifest's ``quality`` section
    (``slam.map_quality.MapQuality.summary``), left out when None; ``changes``: the manifest's ``changes`` section
    (``slam.map_changes.MapChanges.summary``), left out when None.
    """
    path = Path(path)
    if not keyframes:
        raise MapError(f"{path}: no keyframes to save (the log was empty or too short)")
    if sessions is None:
        sessions = [Session(session_info(creation or {}), frame_poses, frame_stamps)]
    keyframe_sessions = np.zeros(len(keyframes), np.int64) if keyframe_sessions is None else keyframe_sessions
    keyframe_sessions = np.asarray(keyframe_sessions, dtype=np.int64)
    if len(keyframe_sessions) != len(keyframes) or set(keyframe_sessions.tolist()) != set(range(len(sessions))):
        raise MapError(f"{path}: every keyframe needs a session, and every session keyframes")
    check_target(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    poses = np.stack([kf.pose for kf in keyframes])
    if map_cloud is None:
        map_cloud = build_map_cloud(poses, [kf.submap for kf in keyframes], config.map.map_voxel)

    with atomic_folder(path) as tmp:
        frames = np.array([kf.frame_index for kf in keyframes], dtype=np.int64)
        np.savez(
            tmp / "keyframes.npz",
            ids=np.array([kf.id for kf in keyframes], dtype=np.int64),
            poses=poses,
            stamps=np.array([kf.stamp for kf in keyframes], dtype=np.float64),
            frames=frames,
            sessions=keyframe_sessions,
            deskew_errors=np.array([kf.deskew_error_deg for kf in keyframes], dtype=np.float64),
        )
        np.save(tmp / "fingerprints.npy", np.stack([kf.fingerprint for kf in keyframes]).astype(np.float32))
        (tmp / "submaps").mkdir()
        sizes = [len(kf.submap) for kf in keyframes]
        np.save(tmp / "submaps" / "offsets.npy", np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))
        np.save(tmp / "submaps" / "points.npy", np.concatenate([kf.submap for kf in keyframes]).astype(np.float32))
        if all(kf.normals is not None for kf in keyframes):
            np.save(
                tmp / "submaps" / "normals.npy", np.concatenate([kf.normals for kf in keyframes]).astype(np.float16)
            )
        ply = point_cloud(map_cloud)
        if not o3d.io.write_point_cloud(str(tmp / "map.ply"), ply):
            raise MapError(f"{tmp / 'map.ply'}: open3d could not write the map cloud")
        graph.save_g2o(tmp / "graph.g2o")
        _write_poses(tmp, sessions[0])  # session 0 at the top level too, where version 2 readers look
        for k, session in enumerate(sessions):
            _write_poses(tmp / "sessions" / str(k), session)
        accepted = [lc for lc in loops if lc.accepted]
        _write_csv(tmp / "loops.csv", _loop_rows(accepted, frames, keyframe_sessions))
        rejected = [lc for lc in loops if not lc.accepted]
        _write_csv(tmp / "loops_rejected.csv", _loop_rows(rejected, frames, keyframe_sessions))
        save_config(config, tmp)

        files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
        now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        manifest = {
            "format": MAP_FORMAT_NAME,
            "format_version": MAP_FORMAT_VERSION,
            "units": "m",
            "frames": "world_T_lidar",
            "fingerprint": {
                "method": fingerprint_method,
                "dim": int(keyframes[0].fingerprint.shape[-1]),
                "weights_sha256": weights_sha256,
            },
            "counts": {
                "keyframes": len(keyframes),
                "frames": int(len(sessions[0].poses)),
                "sessions": len(sessions),
                "loops_accepted": sum(lc.accepted for lc in loops),
                "loops_rejected": sum(not lc.accepted for lc in loops),
                "map_points": int(len(map_cloud)),
            },
            "created": {
                "tool": "locnet-slam",
                "tool_version": __version__,
                "time": now,
                "host": socket.gethostname(),
                **(creation or {}),
            },
            "sessions": [
                {
                    "time": now,
                    **session.info,
                    "frames": len(session.poses),
                    "keyframes": int(np.sum(keyframe_sessions == k)),
                }
                for k, session in enumerate(sessions)
            ],
            **({"quality": quality} if quality is not None else {}),
            **({"changes": changes} if changes is not None else {}),
            "config": config.model_dump(mode="json"),
            "files": {name: _sha256(tmp / name) for name in files},
        }
        # The manifest goes last: a folder without it is never taken for a map.
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str))
    return path


def session_info(creation: dict) -> dict:
    """A session's manifest entry from its mapping run's creation info: input path and format, frame range, skipped
    frames, seconds (``save_prior_map`` adds the time, frames and keyframes)."""
    keys = ("input_path", "input_format", "frame_range", "skipped_frames", "seconds")
    return {key: creation[key] for key in keys if key in creation}


def _write_poses(folder: Path, session: Session) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    write_trajectory(folder / "poses_kitti.txt", session.poses, format="kitti")
    stamps = np.asarray(session.stamps, dtype=np.float64)
    stamped = np.isfinite(stamps)  # frames skipped as bad input have no stamp: TUM rows carry their own
    write_trajectory(folder / "poses_tum.txt", session.poses[stamped], stamps[stamped], format="tum")


def read_manifest(path: Path | str) -> dict:
    """The manifest of the map at ``path``, checked for format and version (files are not hashed)."""
    path = Path(path)
    if not path.is_dir():
        raise MapError(f"{path}: no prior map here (folder not found)")
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise MapError(f"{path}: not a prior map ({MANIFEST} missing; an interrupted run leaves none)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"{manifest_path}: corrupt manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MAP_FORMAT_NAME:
        raise MapError(f"{manifest_path}: not a {MAP_FORMAT_NAME} manifest")
    version = manifest.get("format_version")
    if version not in READABLE_FORMAT_VERSIONS:
        raise MapError(
            f"{path}: map format version {version!r}; this locnet-slam {__version__} reads versions "
            f"{', '.join(map(str, READABLE_FORMAT_VERSIONS))} (rebuild the map with `locnet-slam map`)"
        )
    for key in ("files", "fingerprint", "units", "frames"):
        if key not in manifest:
            raise MapError(f"{manifest_path}: corrupt manifest (no {key!r} entry)")
    return manifest


def load_prior_map(path: Path | str, expected_weights_sha256: str | None = None, verify: bool = True) -> PriorMap:
    """Read a prior map, checking version, file checksums (``verify``) and, if given, the LocNet weights."""
    path = Path(path)
    manifest = read_manifest(path)
    for name, digest in manifest["files"].items():
        file = path / name
        if not file.is_file():
            raise MapError(f"{file}: missing from the prior map")
        if verify and _sha256(file) != digest:
            raise MapError(f"{file}: checksum mismatch (the file changed after the map was written)")
    fingerprint = manifest["fingerprint"]
    weights = fingerprint.get("weights_sha256")
    if expected_weights_sha256 is not None and weights != expected_weights_sha256:
        raise MapError(
            f"{path}: built with {fingerprint.get('method')} weights sha256 {weights}, but the weights in use have "
            f"{expected_weights_sha256}; fingerprints are not comparable (rebuild the map or pass its weights)"
        )
    try:
        keyframes = np.load(path / "keyframes.npz")
        cloud = o3d.io.read_point_cloud(str(path / "map.ply"))
        prior = PriorMap(
            path=path,
            manifest=manifest,
            keyframe_ids=keyframes["ids"],
            keyframe_poses=keyframes["poses"],
            keyframe_stamps=keyframes["stamps"],
            keyframe_frames=keyframes["frames"],
            fingerprints=np.load(path / "fingerprints.npy", mmap_mode="r"),
            map_cloud=np.asarray(cloud.points),
            loops=_read_loops(path / "loops.csv"),
            fingerprint_method=fingerprint["method"],
            weights_sha256=weights,
            keyframe_sessions=keyframes["sessions"] if "sessions" in keyframes.files else None,
            keyframe_deskew_errors=keyframes["deskew_errors"] if "deskew_errors" in keyframes.files else None,
            _submap_points=np.load(path / "submaps" / "points.npy", mmap_mode="r"),
            _submap_offsets=np.load(path / "submaps" / "offsets.npy"),
            _submap_normals=np.load(normals, mmap_mode="r")
            if (normals := path / "submaps" / "normals.npy").is_file()
            else None,
        )
    except (OSError, KeyError, ValueError) as exc:
        raise MapError(f"{path}: unreadable prior map ({exc})") from None
    k = len(prior.keyframe_ids)
    if prior.keyframe_poses.shape != (k, 4, 4) or len(prior.fingerprints) != k or len(prior._submap_offsets) != k + 1:
        raise MapError(f"{path}: inconsistent prior map (keyframes, fingerprints and submaps disagree in count)")
    if len(prior.keyframe_sessions) != k or set(prior.keyframe_sessions.tolist()) != set(range(len(prior.sessions))):
        raise MapError(f"{path}: inconsistent prior map (keyframes.npz and the manifest disagree on the sessions)")
    if prior._submap_normals is not None and prior._submap_normals.shape != prior._submap_points.shape:
        raise MapError(f"{path}: inconsistent prior map (submaps/normals.npy does not match submaps/points.npy)")
    return prior
