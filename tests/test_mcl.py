"""MCL on synthetic range-only observations: no LiDAR, a rectangular loop of keyframes every 2 m."""

import numpy as np
import pytest

from slam.config import RelocConfig
from slam.relocalization.mcl import ParticleFilter, effective_sample_size, low_variance_resample

LOOP = 1200.0  # metres: a 400 x 200 m block


def on_loop(s: float) -> np.ndarray:
    """(x, y, yaw) at arc length s along the block, driven counter-clockwise."""
    s = s % LOOP
    for length, start, heading in (
        (400, (0, 0), 0.0),
        (200, (400, 0), np.pi / 2),
        (400, (400, 200), np.pi),
        (200, (0, 200), -np.pi / 2),
    ):
        if s < length:
            return np.array([start[0] + s * np.cos(heading), start[1] + s * np.sin(heading), heading])
        s -= length
    raise AssertionError


KEYFRAMES = np.array([on_loop(s)[:2] for s in np.arange(0, LOOP, 2.0)])


def body_delta(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    d = b[:2] - a[:2]
    c, s = np.cos(a[2]), np.sin(a[2])
    return c * d[0] + s * d[1], -s * d[0] + c * d[1], (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi


def observe(xy: np.ndarray, k: int, rng: np.random.Generator, outliers: float) -> np.ndarray:
    """The top-k nearest keyframes (what a good fingerprint match returns), sometimes random ones."""
    if rng.random() < outliers:
        return KEYFRAMES[rng.integers(0, len(KEYFRAMES), k)]
    return KEYFRAMES[np.argsort(np.linalg.norm(KEYFRAMES - xy, axis=1))[:k]]


def drive(pf: ParticleFilter, s0: float, frames: int, rng, k=3, outliers=0.1, step=1.0, start_frame=0):
    """Drive from arc length s0; returns (truth, estimate, converged) per frame."""
    out, previous = [], None
    for f in range(frames):
        truth = on_loop(s0 + f * step)
        delta = None if previous is None else body_delta(previous, truth)
        estimate = pf.step(delta, observe(truth[:2], k, rng, outliers))
        out.append((truth, estimate, pf.converged))
        previous = truth
    return out


def errors(truth, estimate):
    return float(np.hypot(estimate.x - truth[0], estimate.y - truth[1])), float(
        np.degrees(abs((estimate.yaw - truth[2] + np.pi) % (2 * np.pi) - np.pi))
    )


@pytest.mark.parametrize("top_k", [1, 3])
def test_converges_on_the_right_place_and_heading(top_k):
    config = RelocConfig(particles=2000, top_k=top_k, seed=3)
    rng = np.random.default_rng(0)
    successes = 0
    for s0 in (50.0, 430.0, 700.0, 1010.0):
        pf = ParticleFilter(config, KEYFRAMES)
        run = drive(pf, s0, 80, rng, k=top_k)
        converged = [i for i, (_, _, c) in enumerate(run) if c]
        assert converged, f"no convergence from s0={s0}"
        truth, estimate, _ = run[-1]
        t, r = errors(truth, estimate)
        successes += t < 1.0 and r < 5.0
    assert successes >= 3


def test_same_seed_same_particles_other_seed_differs():
    config = RelocConfig(particles=500)
    runs = []
    for seed in (7, 7, 8):
        pf = ParticleFilter(config, KEYFRAMES, seed=seed)
        drive(pf, 100.0, 15, np.random.default_rng(1))
        runs.append(pf.particles.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


def test_kidnapped_filter_recovers():
    config = RelocConfig(particles=2000, seed=5)
    rng = np.random.default_rng(2)
    pf = ParticleFilter(config, KEYFRAMES)
    first = drive(pf, 120.0, 60, rng, outliers=0.0)
    assert first[-1][2] and errors(*first[-1][:2])[0] < 1.0
    # Teleport to the far side of the block: odometry says we moved 1 m, observations say otherwise.
    second = drive(pf, 720.0, 80, rng, outliers=0.0)
    assert not all(c for _, _, c in second), "the filter never noticed the kidnapping"
    truth, estimate, converged = second[-1]
    t, r = errors(truth, estimate)
    assert converged and t < 1.5 and r < 5.0


def test_no_observations_never_converge():
    pf = ParticleFilter(RelocConfig(particles=1000), KEYFRAMES)
    for _ in range(30):
        estimate = pf.step((1.0, 0.0, 0.0), None)
    assert not pf.converged and estimate.weight < 0.05  # no mode stands out of particles spread over the map


def test_low_variance_resampling_properties():
    rng = np.random.default_rng(0)
    weights = rng.random(1000) ** 4
    weights[::7] = 0.0
    weights /= weights.sum()
    survivors = low_variance_resample(weights, rng)
    assert len(survivors) == 1000 and np.all(np.diff(survivors) >= 0)
    counts = np.bincount(survivors, minlength=1000)
    expected = weights * 1000
    # Systematic resampling: each particle is copied floor or ceil of N w times, zero weights never.
    assert np.all(counts >= np.floor(expected)) and np.all(counts <= np.ceil(expected))
    assert counts[::7].sum() == 0
    uniform = np.full(50, 1 / 50)
    np.testing.assert_array_equal(low_variance_resample(uniform, rng), np.arange(50))
    assert effective_sample_size(uniform) == pytest.approx(50)


def test_spread_criterion_needs_min_frames_of_tight_particles():
    config = RelocConfig(particles=400, min_frames=4, converged_spread=2.0, converged_yaw_spread_deg=10.0)
    pf = ParticleFilter(config, KEYFRAMES, seed=0)
    pf.particles[:, :2] = pf.rng.normal([100.0, 0.0], 0.3, (400, 2))
    pf.particles[:, 2] = pf.rng.normal(0.0, 0.02, 400)
    states = []
    for _ in range(6):
        estimate = pf.step(None, None)
        states.append(pf.converged)
    assert estimate.spread < 1.0 and states == [False, False, False, True, True, True]
    pf.particles[:, 2] = pf.rng.uniform(-np.pi, np.pi, 400)  # tight in position, heading unknown
    pf.step(None, None)
    assert not pf.converged


def test_estimate_is_the_dominant_mode_not_the_mean_of_all_particles():
    """95 % of the weight tight at one place, 5 % at another 300 m away: the overall mean lies between them
    and the overall spread is ~65 m, yet the filter has found the place."""
    config = RelocConfig(particles=1000, min_frames=2)
    pf = ParticleFilter(config, KEYFRAMES, seed=0)
    pf.particles[:950, :2] = pf.rng.normal([100.0, 0.0], 0.5, (950, 2))
    pf.particles[950:, :2] = pf.rng.normal([400.0, 0.0], 0.5, (50, 2))
    pf.particles[:, 2] = pf.rng.normal(0.0, 0.02, 1000)
    for _ in range(2):
        estimate = pf.step(None, None)
    assert estimate.weight == pytest.approx(0.95) and abs(estimate.x - 100.0) < 0.2 and estimate.spread < 1.0
    assert pf.converged
    # An even split is no mode: not converged, whatever the spread within each half.
    pf.particles[500:, :2] = pf.rng.normal([400.0, 0.0], 0.5, (500, 2))
    for _ in range(2):
        estimate = pf.step(None, None)
    assert estimate.weight == pytest.approx(0.5) and not pf.converged
