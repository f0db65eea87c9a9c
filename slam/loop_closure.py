"""Loop candidates (``LoopDetector``) and their verification off the frame loop (``LoopCloser``).

Candidates: nearest keyframe fingerprints, excluding the keyframes just driven past.

A keyframe is a candidate for the query only when at least ``exclude_recent_distance`` metres of
odometry travel separate them: consecutive keyframes look alike without being a revisit. Candidates
are the ``top_k`` nearest fingerprints (kd-tree, ``locnet.index.FingerprintIndex``) whose distance is
below the threshold: ``LoopConfig.max_fingerprint_distance``, else the fingerprinter's calibrated
``suggested_threshold``, else none (top-k only, geometry alone decides). A fingerprinter with a ``rerank``
(``locnet++rerank``) ranks the kd-tree's shortlist by its own distance, and the threshold applies to that.
"""

from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

from locnet.index import FingerprintIndex, Rerank
from slam.config import LoopConfig
from slam.types import Keyframe, LoopCandidate, LoopClosure
from slam.verification import LoopVerifier, PreparedSubmap


def candidate_threshold(config: LoopConfig, suggested_threshold: float | None = None) -> float:
    """Fingerprints farther apart than this are no loop candidates (inf: no threshold, top-k only)."""
    threshold = config.max_fingerprint_distance if config.max_fingerprint_distance is not None else suggested_threshold
    return np.inf if threshold is None else float(threshold)


class LoopDetector:
    def __init__(self, config: LoopConfig, suggested_threshold: float | None = None, rerank: Rerank | None = None):
        self.config = config
        self.threshold = candidate_threshold(config, suggested_threshold)
        self.rerank = rerank
        self._fingerprints: list[np.ndarray] = []
        self._travelled: list[float] = []
        self._index: FingerprintIndex | None = None

    def __len__(self) -> int:
        return len(self._fingerprints)

    def add(self, fingerprint: np.ndarray, travelled: float) -> list[LoopCandidate]:
        """Candidates for the new keyframe (id = its insertion order), then remember it."""
        query = len(self._fingerprints)
        # Travel only grows, so the eligible keyframes are a prefix of the list.
        eligible = int(np.searchsorted(self._travelled, travelled - self.config.exclude_recent_distance, side="right"))
        candidates = []
        if eligible:
            if self._index is None or len(self._index) != eligible:  # rebuilt only when the prefix grew
                self._index = FingerprintIndex(
                    np.stack(self._fingerprints[:eligible]), self.config.index_backend, rerank=self.rerank
                )
            distances, matches = self._index.query(fingerprint, k=self.config.top_k)
            candidates = [
                LoopCandidate(query, int(match), float(distance))
                for distance, match in zip(np.atleast_1d(distances), np.atleast_1d(matches))
                if distance <= self.threshold
            ]
        self._fingerprints.append(np.asarray(fingerprint, dtype=np.float32))
        self._travelled.append(float(travelled))
        return candidates


@dataclass
class LoopJob:
    """One keyframe's loop candidates to verify, nearest fingerprint first."""

    query: Keyframe
    # (candidate, its match keyframe, match_T_query the graph predicts, odometry travel from match to query in m)
    candidates: list[tuple[LoopCandidate, Keyframe, np.ndarray, float]]


@dataclass
class LoopVerdict:
    query: int  # keyframe id
    closures: list[LoopClosure]  # the verified candidates in order; the last one is accepted if any is
    seconds: float  # time the verification took


class LoopCloser:
    """Verifies each keyframe's candidates nearest first until one is accepted, keyframe after keyframe in the
    order submitted: in line (``background`` False: ``submit`` returns once the verdict is in) or by one worker
    thread while the frame loop goes on (Open3D's ICP and SciPy's kd-tree queries, the bulk of a verification,
    run without the GIL).

    Right after an accepted loop the next ``min_loop_interval`` keyframes add little: their candidates are
    dropped unverified (verification is the costly stage)."""

    def __init__(self, verifier: LoopVerifier, config: LoopConfig, background: bool = False):
        self.verifier = verifier
        self.config = config
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="loop-verification") if background else None
        self._pending: deque[Future[LoopVerdict]] = deque()
        self._arrived: list[LoopVerdict] = []
        self._last_loop_keyframe = -(10**9)  # read and written by whoever verifies: one thread at a time

    @property
    def pending(self) -> int:
        """Jobs submitted whose verdict has not been collected."""
        return len(self._pending)

    def submit(self, job: LoopJob) -> None:
        if self._worker is None:
            self._arrived.append(self._verify(job))
        else:
            self._pending.append(self._worker.submit(self._verify, job))

    def verdicts(self, wait: bool = False) -> list[LoopVerdict]:
        """The verdicts in since the last call, in submission order (a worker's exception is raised here);
        ``wait``: every outstanding one."""
        while self._pending and (wait or self._pending[0].done()):
            self._arrived.append(self._pending.popleft().result())
        arrived, self._arrived = self._arrived, []
        return arrived

    def close(self) -> None:
        """Stop the worker: pending jobs are dropped, the running one finishes."""
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._pending.clear()

    def _verify(self, job: LoopJob) -> LoopVerdict:
        started = time.perf_counter()
        if job.query.id - self._last_loop_keyframe < self.config.min_loop_interval:
            return LoopVerdict(job.query.id, [], 0.0)
        prepared: dict[int, PreparedSubmap] = {}  # the query's normals etc. serve all of its candidates

        def prepared_submap(keyframe: Keyframe) -> PreparedSubmap:  # verify calls it only past the odometry gate
            if keyframe.id not in prepared:
                prepared[keyframe.id] = self.verifier.prepare(keyframe.submap, keyframe.normals)
            return prepared[keyframe.id]

        closures = []
        for candidate, match, predicted, travelled in job.candidates:
            closure = self.verifier.verify(
                candidate,
                partial(prepared_submap, job.query),
                partial(prepared_submap, match),
                predicted,
                travelled,
                max(job.query.deskew_error_deg, match.deskew_error_deg),
            )
            closures.append(closure)
            if closure.accepted:
                self._last_loop_keyframe = job.query.id
                break
        return LoopVerdict(job.query.id, closures, time.perf_counter() - started)
