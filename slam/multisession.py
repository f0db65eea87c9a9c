"""Multi-session maps: a later drive mapped into a prior map's frame (``ExtendingMapper``), maps joined into one
(``join_maps``: two saved maps by ``merge_maps``, a fleet's logs by ``slam.batch``).

One GTSAM graph (``slam.pose_graph``) holds every session, each its own odometry chain: the prior factor holds the
first session's first keyframe, and later sessions are tied to the map only by verified inter-session loops (robust
loop factors, like every loop). ``SessionLinker`` finds those loops: each keyframe of a chain (a new drive's, or a
second map's) against the map's nearest fingerprints, verified by the same ``LoopVerifier`` and gates as the loops
within a session. A chain that is not placed yet keeps mapping on its own and joins when its loops arrive.
"""

from __future__ import annotations

from collections import OrderedDict, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from locnet.index import FingerprintIndex, Rerank
from slam.config import GraphConfig, LoopConfig, PipelineConfig
from slam.loop_closure import candidate_threshold
from slam.map_changes import MapChanges, current_map_cloud, detect_changes
from slam.map_io import (
    MapError,
    PriorMap,
    Session,
    _read_loops,
    frame_poses_from_keyframes,
    loop_from_row,
    save_prior_map,
)
from slam.map_quality import MapQuality, assess_map
from slam.mapping import Mapper, MappingResult
from slam.odometry import OdometryStart
from slam.pose_graph import PoseGraph, load_g2o
from slam.relocalization.pipeline import submap_source
from slam.relocalization.tracking import SubmapSource
from slam.types import DataError, Fingerprinter, Keyframe, LoopCandidate, LoopClosure, inv
from slam.verification import LoopVerifier, PreparedSubmap

UNCONFIRMED = "unconfirmed: no second inter-session loop agreed on the session's placement"
# Map submaps kept prepared for verification: a drive along the map meets the same few map keyframes in the
# candidates of consecutive keyframes, while preparing all of a large map's would hold every submap's kd-trees.
PREPARED_SUBMAPS = 64


def check_compatible(prior: PriorMap, fingerprinter: Fingerprinter) -> None:
    """Raise MapError unless ``fingerprinter`` makes fingerprints comparable with the map's."""
    if (prior.fingerprint_method, prior.weights_sha256) != (fingerprinter.method, fingerprinter.weights_sha256):
        raise MapError(
            f"{prior.path}: fingerprints by {prior.fingerprint_method} (weights sha256 {prior.weights_sha256}), but "
            f"this run uses {fingerprinter.method} ({fingerprinter.weights_sha256}): they are not comparable "
            "(pass the map's --method / --weights)"
        )


def chain_travel(poses: np.ndarray, sessions: np.ndarray) -> np.ndarray:
    """Distance (m) along each session's keyframes up to each keyframe (a session boundary adds nothing)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * (np.diff(sessions) == 0)
    return np.concatenate([[0.0], np.cumsum(steps)])


@dataclass
class MapGraph:
    """A map's keyframe chains and loops (keyframe ids are rows; each session's keyframes are consecutive)."""

    sessions: np.ndarray  # (K,) session of each keyframe, numbered in join order
    odometry: np.ndarray  # (K, 4, 4) each keyframe's odometry pose, in its session's own odometry frame
    poses: np.ndarray  # (K, 4, 4) the current estimate, map frame
    loops: list[LoopClosure]  # verified loops by keyframe id: the accepted ones are graph factors

    def __len__(self) -> int:
        return len(self.sessions)

    def appended(self, other: MapGraph, map_T_other: np.ndarray, links: list[LoopClosure]) -> MapGraph:
        """This map with ``other``'s sessions after its own (ids and session numbers follow this map's), placed by
        ``map_T_other`` and tied by the inter-session loops ``links`` (ids already in the joint numbering)."""
        offset = len(self)
        shifted = [replace(loop, query=loop.query + offset, match=loop.match + offset) for loop in other.loops]
        return MapGraph(
            np.concatenate([self.sessions, other.sessions + int(self.sessions.max()) + 1]),
            np.concatenate([self.odometry, other.odometry]),
            np.concatenate([self.poses, map_T_other @ other.poses]),
            self.loops + shifted + list(links),
        )

    def optimized(self, config: GraphConfig) -> tuple[PoseGraph, np.ndarray]:
        """One pose graph of every session, batch-optimized from the current estimate: the graph and (K,4,4) poses."""
        graph = PoseGraph(config)
        for i in range(len(self)):
            new_chain = i > 0 and self.sessions[i] != self.sessions[i - 1]
            graph.add_keyframe(self.odometry[i], initial=self.poses[i], new_chain=new_chain)
        for loop in self.loops:
            if loop.accepted:
                graph.add_loop(loop.query, loop.match, loop.match_T_query)
        poses = graph.optimize()
        graph.reject_dropped(self.loops)
        return graph, poses


def read_map_graph(prior: PriorMap) -> MapGraph:
    """The saved map's chains and loops: odometry edges and loop measurements from graph.g2o, estimates from
    keyframes.npz, loop verdicts from loops.csv / loops_rejected.csv."""
    path = prior.path / "graph.g2o"
    vertices, edges = load_g2o(path)
    sessions = np.asarray(prior.keyframe_sessions, dtype=np.int64)
    if len(vertices) != len(prior) or np.any(np.diff(sessions) < 0):
        raise MapError(f"{path}: does not match keyframes.npz (keyframe count or session order)")
    deltas: dict[int, np.ndarray] = {}
    measured: dict[tuple[int, int], list[np.ndarray]] = defaultdict(list)
    for a, b, a_T_b in edges:
        # The first edge between consecutive keyframes of one session is odometry (added with the keyframe);
        # every other edge is a loop factor X(match) -> X(query).
        if b == a + 1 and sessions[a] == sessions[b] and b not in deltas:
            deltas[b] = a_T_b
        else:
            measured[(b, a)].append(a_T_b)
    odometry = prior.keyframe_poses.copy()  # each chain starts at its first keyframe's estimate
    for i in range(1, len(prior)):
        if sessions[i] == sessions[i - 1]:
            if i not in deltas:
                raise MapError(f"{path}: no odometry edge into keyframe {i}")
            odometry[i] = odometry[i - 1] @ deltas[i]
    loops = []
    for row in prior.loops:
        pair = (row["query_keyframe"], row["match_keyframe"])
        if not measured.get(pair):
            raise MapError(f"{path}: loop {pair[0]} -> {pair[1]} of loops.csv has no edge in the graph")
        loops.append(loop_from_row(row, measured[pair].pop(0)))
    rejected = prior.path / "loops_rejected.csv"
    loops += [loop_from_row(row) for row in (_read_loops(rejected) if rejected.is_file() else [])]
    return MapGraph(sessions, odometry, prior.keyframe_poses.copy(), loops)


def reanchored_sessions(prior: PriorMap, keyframe_poses: np.ndarray) -> list[Session]:
    """The map's sessions with every frame moved as its keyframe moved, to ``keyframe_poses`` (K,4,4)."""
    sessions = []
    for k, info in enumerate(prior.sessions):
        rows = np.flatnonzero(prior.keyframe_sessions == k)
        poses = frame_poses_from_keyframes(
            prior.session_poses(k), prior.keyframe_frames[rows], prior.keyframe_poses[rows], keyframe_poses[rows],
            map_frame=True,
        )  # fmt: skip
        sessions.append(Session(info, poses, prior.session_stamps(k)))
    return sessions


class SessionLinker:
    """Places one chain of keyframes (a later drive, or a second map) in a map by inter-session loops.

    Every map keyframe is a candidate (no odometry travel separates sessions): the ``top_k`` nearest fingerprints
    within the loop threshold, ``max_verifications`` of them verified nearest first, and ``min_loop_interval``
    keyframes left out after an accepted loop, as within a session. Until the chain is placed nothing predicts
    where its keyframe is in the map, so the odometry gates cannot apply (``travelled`` inf) while every other gate
    does; and one look-alike place that passes them must not place a whole session, so a loop places the chain only
    once a second one, some keyframes on, agrees with it by the odometry gate over the travel between them. Once
    placed, a candidate is predicted through the latest loop and gated over that path: the chain's travel since it,
    plus the map's between the two matches.
    """

    def __init__(
        self,
        poses: np.ndarray,
        sessions: np.ndarray,
        fingerprints: np.ndarray,
        submap: SubmapSource,
        verifier: LoopVerifier,
        config: LoopConfig,
        suggested_threshold: float | None = None,
        deskew_errors: np.ndarray | None = None,
        rerank: Rerank | None = None,
    ):
        """``deskew_errors``: each map keyframe's ``Keyframe.deskew_error_deg`` (None: all 0); ``rerank``: the
        fingerprinter's (``LoopDetector``)."""
        self.poses = poses
        self.deskew_errors = np.zeros(len(poses)) if deskew_errors is None else np.asarray(deskew_errors)
        self.travel = chain_travel(poses, sessions)
        self.index = FingerprintIndex(fingerprints, config.index_backend, rerank=rerank)
        self.threshold = candidate_threshold(config, suggested_threshold)
        self.submap = submap
        self.verifier = verifier
        self.config = config
        self.placement: np.ndarray | None = None  # map_T_chain, from the latest accepted loop
        self.links: list[LoopClosure] = []  # every verified candidate; the accepted ones tie the chain to the map
        self._anchor: tuple[float, int] = (0.0, 0)  # chain travel and map keyframe of the latest accepted loop
        self._pending: list[tuple[LoopClosure, np.ndarray, float]] = []  # (loop, its placement, chain travel)
        self._last_loop = -(10**9)
        self._prepared: OrderedDict[int, PreparedSubmap] = OrderedDict()

    @property
    def placed(self) -> bool:
        return self.placement is not None

    def link(self, query_id: int, keyframe: Keyframe, chain_pose: np.ndarray, travelled: float) -> list[LoopClosure]:
        """Verify ``keyframe`` (``query_id``: its id in the joined map; ``chain_pose``: its pose in the chain's
        frame; ``travelled``: the chain's travel up to it, m) against the map; returns the verified candidates."""
        if keyframe.id - self._last_loop < self.config.min_loop_interval:
            return []
        distances, matches = self.index.query(keyframe.fingerprint, k=self.config.top_k)
        candidates = [
            LoopCandidate(query_id, int(match), float(distance))
            for distance, match in zip(np.atleast_1d(distances), np.atleast_1d(matches))
            if distance <= self.threshold
        ]
        query: list[PreparedSubmap] = []  # prepared once, when the first candidate reaches ICP

        def prepared_query() -> PreparedSubmap:
            if not query:
                query.append(self.verifier.prepare(keyframe.submap, keyframe.normals))
            return query[0]

        closures = []
        for candidate in candidates[: self.config.max_verifications]:
            match = candidate.match
            if self.placement is None:
                predicted, path = np.eye(4), np.inf
            else:
                predicted = inv(self.poses[match]) @ self.placement @ chain_pose
                path = abs(travelled - self._anchor[0]) + abs(self.travel[match] - self.travel[self._anchor[1]])
            closure = self.verifier.verify(
                candidate,
                prepared_query,
                lambda match=match: self._map_submap(match),
                predicted,
                path,
                max(keyframe.deskew_error_deg, float(self.deskew_errors[match])),
            )
            closure.extra["inter_session"] = True
            closures.append(closure)
            if closure.accepted:
                self._last_loop = keyframe.id
                placement = self.poses[match] @ closure.match_T_query @ inv(chain_pose)
                if self.placement is None:
                    self._confirm(closure, placement, chain_pose, travelled)
                else:
                    self._place(placement, travelled, match)
                break
        self.links.extend(closures)
        return closures

    def _confirm(self, closure: LoopClosure, placement: np.ndarray, chain_pose: np.ndarray, travelled: float) -> None:
        """Place the chain when an earlier accepted loop agrees with this one; else keep this one waiting."""
        for earlier, earlier_placement, earlier_travel in self._pending:
            predicted = inv(self.poses[closure.match]) @ earlier_placement @ chain_pose
            path = abs(travelled - earlier_travel) + abs(self.travel[closure.match] - self.travel[earlier.match])
            distance, turn = self.verifier.correction(predicted, closure.match_T_query)
            if distance <= self.verifier.allowed_correction(path) and turn <= self.verifier.allowed_turn(path):
                earlier.accepted, earlier.reason = True, "accepted"
                self._pending.clear()
                self._place(placement, travelled, closure.match)
                return
        closure.accepted, closure.reason = False, UNCONFIRMED
        self._pending.append((closure, placement, travelled))

    def _place(self, placement: np.ndarray, travelled: float, match: int) -> None:
        self.placement, self._anchor = placement, (travelled, match)

    def _map_submap(self, i: int) -> PreparedSubmap:
        """Map keyframe ``i``'s submap prepared for verification; the recently used ones are kept."""
        if i not in self._prepared:
            self._prepared[i] = self.verifier.prepare(*self.submap(i))
            if len(self._prepared) > PREPARED_SUBMAPS:
                self._prepared.popitem(last=False)
        self._prepared.move_to_end(i)
        return self._prepared[i]


@dataclass
class JoinedMap:
    """Every session's keyframes (ids 0..K-1, optimized poses), the graph holding them, every verified loop, the
    sessions in join order with their frames in the map frame, and the session of each keyframe."""

    keyframes: list[Keyframe]
    graph: PoseGraph
    loops: list[LoopClosure]
    sessions: list[Session]
    keyframe_sessions: np.ndarray
    changes: MapChanges | None = None  # where a later session disagrees with an earlier one (``joined_changes``)

    @property
    def inter_session_loops(self) -> list[LoopClosure]:
        """The accepted loops between two sessions."""
        s = self.keyframe_sessions
        return [loop for loop in self.loops if loop.accepted and s[loop.query] != s[loop.match]]


class ExtendingMapper(Mapper):
    """``Mapper`` for a later drive of a prior map: the drive maps in its own chain as usual (its own loops, its own
    graph), and each of its keyframes is also linked to the prior map (``SessionLinker``). ``finish()`` optimizes one
    graph of every session; then ``graph`` is that graph, ``joined`` the whole map, and the result's ``poses`` the
    drive's in the map frame."""

    def __init__(
        self,
        config: PipelineConfig,
        fingerprinter: Fingerprinter,
        prior: PriorMap,
        start: OdometryStart | None = None,
    ):
        check_compatible(prior, fingerprinter)
        super().__init__(config, fingerprinter, start)
        self.prior = prior
        self.prior_graph = read_map_graph(prior)
        self.linker = SessionLinker(
            self.prior_graph.poses, self.prior_graph.sessions, prior.fingerprints, submap_source(prior),
            self.verifier, config.loops, fingerprinter.suggested_threshold, prior.keyframe_deskew_errors,
            fingerprinter.rerank,
        )  # fmt: skip
        self.joined: JoinedMap | None = None

    def _repair_start(self) -> None:
        """None: the linker placed the drive by its odometry poses as they were, and a later drive's start is tied
        to the map by its inter-session loops."""

    def _propose_loops(self, keyframe: Keyframe) -> None:
        super()._propose_loops(keyframe)
        with self.timed("inter-session loops"):
            self.linker.link(len(self.prior) + keyframe.id, keyframe, self.graph.pose(keyframe.id), self.travelled)

    def _assess(self, keyframe_poses: np.ndarray, keyframe_frames: np.ndarray) -> MapQuality | None:
        return None  # the drive alone is not the map: ``finish`` assesses the joined one

    def finish(self) -> MappingResult:
        result = super().finish()
        if not self.linker.placed:
            raise DataError(
                f"no inter-session loop with the prior map {self.prior.path} ({len(self.linker.links)} candidates "
                "verified, none placed the drive): it does not overlap the map, or changed beyond recognition; "
                "nothing written"
            )
        own = MapGraph(
            np.zeros(len(result.keyframes), np.int64), self.graph.odometry_poses,
            np.stack([kf.pose for kf in result.keyframes]), result.loops,
        )  # fmt: skip
        joint = self.prior_graph.appended(own, self.linker.placement, self.linker.links)
        with self.timed("batch optimization"):
            self.graph, poses = joint.optimized(self.config.graph)
        offset = len(self.prior)
        own_frames = np.array([kf.frame_index for kf in result.keyframes])
        result.poses = frame_poses_from_keyframes(
            result.odometry_poses, own_frames, own.odometry, poses[offset:], map_frame=True
        )
        keyframes = [replace(self.prior.keyframe(i), pose=poses[i]) for i in range(offset)]
        keyframes += [replace(kf, id=offset + kf.id, pose=poses[offset + kf.id]) for kf in result.keyframes]
        # The drive's manifest entry is the pipeline's to give (it knows the log).
        sessions = reanchored_sessions(self.prior, poses[:offset]) + [Session({}, result.poses, result.stamps)]
        self.joined = JoinedMap(keyframes, self.graph, joint.loops, sessions, joint.sessions)
        result.keyframes, result.loops = keyframes, joint.loops
        with self.timed("map quality"):
            result.quality = assess_joined_map(self.joined, self.config, self.verifier)
        with self.timed("map changes"):
            self.joined.changes = result.changes = joined_changes(self.joined, self.config, self.verifier)
        return result


@dataclass
class MapPart:
    """One map to join (``join_maps``): its chains and loops, its keyframes (fingerprints, submaps) and its sessions.
    Keyframes and submaps come on demand (a saved map's are read from its folder)."""

    name: str  # what messages call it: the map's folder or the drive log
    graph: MapGraph  # keyframe ids and session numbers its own
    fingerprints: np.ndarray  # (K, d)
    keyframe: Callable[[int], Keyframe]
    submap: SubmapSource
    sessions: Callable[[np.ndarray], list[Session]]  # its sessions with every frame moved as its keyframes moved to
    # the given (K,4,4) poses
    deskew_errors: np.ndarray  # (K,) each keyframe's ``Keyframe.deskew_error_deg``


def stored_part(prior: PriorMap) -> MapPart:
    """A saved map as a part to join."""
    return MapPart(
        str(prior.path), read_map_graph(prior), prior.fingerprints, prior.keyframe, submap_source(prior),
        lambda poses: reanchored_sessions(prior, poses), prior.keyframe_deskew_errors,
    )  # fmt: skip


def join_maps(parts: Sequence[MapPart], config: PipelineConfig, fingerprinter: Fingerprinter) -> JoinedMap:
    """Every part's sessions in one map, in the first part's frame: each later part linked (``SessionLinker``) to
    the map of the parts before it and placed there by its verified inter-session loops, then one graph of every
    session optimized once. ``fingerprinter``: the one that made the parts' fingerprints (its loop threshold and
    ranking). MapError naming the first part that overlaps none before it."""
    verifier = LoopVerifier(config.verification)
    joint, offsets = parts[0].graph, [0]
    for k, part in enumerate(parts[1:], start=1):
        earlier = parts[:k]
        linker = SessionLinker(
            joint.poses, joint.sessions, np.concatenate([p.fingerprints for p in earlier]),
            _joined_submaps(earlier, offsets), verifier, config.loops, fingerprinter.suggested_threshold,
            np.concatenate([p.deskew_errors for p in earlier]), fingerprinter.rerank,
        )  # fmt: skip
        travel = chain_travel(part.graph.poses, part.graph.sessions)
        for i in range(len(part.graph)):
            linker.link(len(joint) + i, part.keyframe(i), part.graph.poses[i], travel[i])
        if not linker.placed:
            raise MapError(
                f"no overlap found between {' + '.join(p.name for p in earlier)} and {part.name} "
                f"({len(linker.links)} candidates verified, no two agreeing inter-session loops); nothing written"
            )
        offsets.append(len(joint))
        joint = joint.appended(part.graph, linker.placement, linker.links)
    graph, poses = joint.optimized(config.graph)
    keyframes, sessions = [], []
    for part, offset in zip(parts, offsets):
        own = poses[offset : offset + len(part.graph)]
        keyframes += [replace(part.keyframe(i), id=offset + i, pose=own[i]) for i in range(len(part.graph))]
        sessions += part.sessions(own)
    return JoinedMap(keyframes, graph, joint.loops, sessions, joint.sessions)


def _joined_submaps(parts: Sequence[MapPart], offsets: Sequence[int]) -> SubmapSource:
    """The submaps of the map joined from ``parts``, by joint keyframe id (``offsets``: each part's first id)."""
    starts = np.array(offsets[: len(parts)])

    def submap(i: int):
        k = int(np.searchsorted(starts, i, side="right")) - 1
        return parts[k].submap(i - starts[k])

    return submap


def merge_maps(a: PriorMap, b: PriorMap, config: PipelineConfig, fingerprinter: Fingerprinter) -> JoinedMap:
    """``b``'s sessions joined to ``a``'s in ``a``'s frame, with no known relative pose (``join_maps``). MapError when
    no overlap is found."""
    for prior in (a, b):
        check_compatible(prior, fingerprinter)
    return join_maps([stored_part(a), stored_part(b)], config, fingerprinter)


def assess_joined_map(joined: JoinedMap, config: PipelineConfig, verifier: LoopVerifier) -> MapQuality:
    """``slam.map_quality.assess_map`` over every session of a joined map: revisits across sessions are scored too
    (normals estimated for keyframes of maps that stored none)."""
    keyframes = joined.keyframes
    return assess_map(
        np.stack([kf.pose for kf in keyframes]), [kf.submap for kf in keyframes],
        [verifier.normals(kf.submap) if kf.normals is None else kf.normals for kf in keyframes],
        joined.loops, np.array([kf.frame_index for kf in keyframes]), config.quality,
    )  # fmt: skip


def joined_changes(joined: JoinedMap, config: PipelineConfig, verifier: LoopVerifier) -> MapChanges | None:
    """``slam.map_changes.detect_changes`` over every session of a joined map (None: ``changes.enabled`` off)."""
    if not config.changes.enabled:
        return None
    keyframes = joined.keyframes
    return detect_changes(
        np.stack([kf.pose for kf in keyframes]), [kf.submap for kf in keyframes],
        [verifier.normals(kf.submap) if kf.normals is None else kf.normals for kf in keyframes],
        joined.keyframe_sessions, config.changes,
    )  # fmt: skip


def save_joined_map(
    path: Path, joined: JoinedMap, config: PipelineConfig, fingerprinter: Fingerprinter, creation: dict,
    overwrite: bool = False,
) -> Path:  # fmt: skip
    """Write a joined map (``slam.map_io.save_prior_map``: atomically, every session, with its quality, and its
    map cloud as the newest session saw each changed region)."""
    verifier = LoopVerifier(config.verification)
    quality = assess_joined_map(joined, config, verifier)
    if joined.changes is None:
        joined.changes = joined_changes(joined, config, verifier)
    cloud, dropped = current_map_cloud(
        np.stack([kf.pose for kf in joined.keyframes]), [kf.submap for kf in joined.keyframes],
        joined.keyframe_sessions, joined.changes, config.map.map_voxel,
    )  # fmt: skip
    return save_prior_map(
        path, keyframes=joined.keyframes, graph=joined.graph, loops=joined.loops, config=config,
        fingerprint_method=fingerprinter.method, weights_sha256=fingerprinter.weights_sha256,
        sessions=joined.sessions, keyframe_sessions=joined.keyframe_sessions, creation=creation,
        quality=quality.summary(), map_cloud=cloud,
        changes=None if joined.changes is None else joined.changes.summary(dropped), overwrite=overwrite,
    )  # fmt: skip
