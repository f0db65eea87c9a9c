"""slam.loop_closure.LoopCloser: verdicts in submission order, in line or from the worker, the interval after an
accepted loop, and a worker's failure surfacing on the frame loop."""

import threading
import time

import numpy as np
import pytest

from slam.config import LoopConfig
from slam.loop_closure import LoopCloser, LoopJob
from slam.types import Keyframe, LoopCandidate, LoopClosure


class ScriptedVerifier:
    """Accepts the candidates whose match is in ``accept``; each verification takes ``seconds``."""

    def __init__(self, accept=(), seconds=0.0, fail_on=None):
        self.accept, self.seconds, self.fail_on = set(accept), seconds, fail_on
        self.threads = set()

    def prepare(self, points, normals):
        return points

    def verify(self, candidate, query, match, predicted, travelled, deskew_error_deg=0.0):
        self.threads.add(threading.current_thread().name)
        query(), match()
        time.sleep(self.seconds)
        if candidate.match == self.fail_on:
            raise RuntimeError("verification failed")
        accepted = candidate.match in self.accept
        return LoopClosure(
            candidate.query, candidate.match, candidate.fingerprint_distance, predicted, 1.0, 0.0, accepted
        )


def keyframe(i):
    return Keyframe(i, 10 * i, float(i), np.eye(4), np.zeros(4, np.float32), np.zeros((1, 3)))


def job(query, *matches):
    return LoopJob(keyframe(query), [(LoopCandidate(query, m, 0.1), keyframe(m), np.eye(4), 50.0) for m in matches])


# keyframe 20's second candidate is accepted: 21 and 22 follow within min_loop_interval (3) and are dropped
JOBS = [(20, 1, 2, 3), (21, 4), (22, 5), (23, 6, 2)]
EXPECTED = [(20, [(1, False), (2, True)]), (21, []), (22, []), (23, [(6, False), (2, True)])]


def _outcome(verdicts):
    return [(v.query, [(c.match, c.accepted) for c in v.closures]) for v in verdicts]


def test_in_line_each_verdict_is_in_when_submit_returns():
    closer = LoopCloser(ScriptedVerifier(accept={2}), LoopConfig(min_loop_interval=3), background=False)
    outcome = []
    for query, *matches in JOBS:
        closer.submit(job(query, *matches))
        outcome += _outcome(closer.verdicts())
    assert outcome == EXPECTED


def test_the_worker_gives_the_same_verdicts_in_order_without_holding_up_the_caller():
    verifier = ScriptedVerifier(accept={2}, seconds=0.05)
    closer = LoopCloser(verifier, LoopConfig(min_loop_interval=3), background=True)
    started = time.perf_counter()
    for query, *matches in JOBS:
        closer.submit(job(query, *matches))
    submitted = time.perf_counter() - started
    early = closer.verdicts()  # whatever is in already, without waiting
    assert submitted < 0.05 and closer.pending + len(early) == len(JOBS)
    assert _outcome(early + closer.verdicts(wait=True)) == EXPECTED
    assert closer.pending == 0 and verifier.threads == {"loop-verification_0"}
    closer.close()


def test_a_failure_in_the_worker_is_raised_to_the_caller():
    closer = LoopCloser(ScriptedVerifier(fail_on=4), LoopConfig(), background=True)
    closer.submit(job(20, 1))
    closer.submit(job(21, 4))
    with pytest.raises(RuntimeError, match="verification failed"):
        closer.verdicts(wait=True)
    closer.close()
