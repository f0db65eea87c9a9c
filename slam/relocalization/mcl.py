"""Monte-Carlo localization over (x, y, yaw) with range-only observations (LocNet paper, Sec. III-C).

The observation is not a measurement of the particle's own pose: the current scan's fingerprint is matched
in the map's kd-tree and the matched keyframe's position Z weights each particle by a Gaussian of its 2D
distance to Z (a mixture over the top-k matches when k > 1). Yaw is never observed; it becomes observable
through motion, because particles heading the wrong way drift away from later observations.

Pure numpy, knows nothing of files. Seeded: the same seed and inputs give the same particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.config import RelocConfig


@dataclass(frozen=True)
class Estimate:
    """The dominant mode of the particles: its weighted mean, spread and weight (convergence criterion)."""

    x: float
    y: float
    yaw: float
    spread: float  # weighted position std within the mode, sqrt(var x + var y), metres
    yaw_spread: float  # circular std of yaw within the mode, radians
    weight: float  # the mode's share of the total weight


def low_variance_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: indices of the survivors, one random offset for N evenly spaced pointers.

    Keeps every particle whose weight is at least 1/N and has variance lower than multinomial resampling
    (Thrun et al., Probabilistic Robotics, Table 4.4).
    """
    n = len(weights)
    pointers = (rng.random() + np.arange(n)) / n
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0  # guard against round-off leaving the last pointer past the end
    return np.searchsorted(cumulative, pointers, side="right")


def effective_sample_size(weights: np.ndarray) -> float:
    return float(1.0 / np.sum(weights**2))


class ParticleFilter:
    """Particles over (x, y, yaw) in the map frame.

    ``anchors_xy`` are the map's keyframe positions: the global spread samples around them (the vehicle is
    somewhere on the mapped roads), with uniform yaw.
    """

    def __init__(self, config: RelocConfig, anchors_xy: np.ndarray, seed: int | None = None):
        anchors_xy = np.asarray(anchors_xy, dtype=float)
        if anchors_xy.ndim != 2 or anchors_xy.shape[1] != 2 or len(anchors_xy) == 0:
            raise ValueError(f"anchors_xy must be (K, 2) with K > 0, got shape {anchors_xy.shape}")
        self.config = config
        self.anchors_xy = anchors_xy
        self.rng = np.random.default_rng(config.seed if seed is None else seed)
        self.particles = np.zeros((config.particles, 3))
        self.weights = np.full(config.particles, 1.0 / config.particles)
        self.frames_below_spread = 0
        self.frames_position_tight = 0
        self.inconsistent_frames = 0
        self.spread_globally()

    # --- initialisation -------------------------------------------------------------------------

    def spread_globally(self) -> None:
        """Forget everything: particles around random keyframes, uniform yaw (start, or lost)."""
        n = self.config.particles
        picks = self.rng.integers(0, len(self.anchors_xy), n)
        self.particles[:, :2] = self.anchors_xy[picks] + self.rng.normal(0.0, self.config.initial_sigma, (n, 2))
        self.particles[:, 2] = self.rng.uniform(-np.pi, np.pi, n)
        self.weights.fill(1.0 / n)
        self.frames_below_spread = 0
        self.frames_position_tight = 0
        self.inconsistent_frames = 0

    # --- motion ---------------------------------------------------------------------------------

    def predict(self, dx: float, dy: float, dyaw: float) -> None:
        """Move every particle by the odometry step (sensor frame of the previous pose) plus noise."""
        n = len(self.particles)
        step = np.hypot(dx, dy)
        sigma_t = self.config.motion_sigma_t * step + 0.05
        noisy_dx = dx + self.rng.normal(0.0, sigma_t, n)
        noisy_dy = dy + self.rng.normal(0.0, sigma_t, n)
        noisy_dyaw = dyaw + self.rng.normal(0.0, np.radians(self.config.motion_sigma_yaw_deg), n)
        c, s = np.cos(self.particles[:, 2]), np.sin(self.particles[:, 2])
        self.particles[:, 0] += c * noisy_dx - s * noisy_dy
        self.particles[:, 1] += s * noisy_dx + c * noisy_dy
        self.particles[:, 2] = _wrap(self.particles[:, 2] + noisy_dyaw)

    # --- observation ----------------------------------------------------------------------------

    def likelihood(self, observed_xy: np.ndarray) -> np.ndarray:
        """Equal-weight Gaussian mixture over the matched keyframe positions (M, 2), peak 1 per component."""
        observed_xy = np.atleast_2d(observed_xy)
        d2 = np.sum((self.particles[:, None, :2] - observed_xy[None, :, :]) ** 2, axis=2)
        return np.mean(np.exp(-0.5 * d2 / self.config.observation_sigma**2), axis=1)

    def update(self, observed_xy: np.ndarray) -> float:
        """Weight by the observation, resample when the effective sample size drops.

        Returns the observation's consistency: the prior-weighted mean likelihood (1: the observation sits on
        the particles, ~0: it is far from all of them). A floor keeps one wrong match (perceptual aliasing)
        from wiping out the right hypothesis.
        """
        likelihood = self.likelihood(observed_xy)
        consistency = float(np.sum(self.weights * likelihood))
        floor = self.config.outlier_likelihood
        weights = self.weights * ((1.0 - floor) * likelihood + floor)
        self.weights = weights / np.sum(weights)
        if effective_sample_size(self.weights) < self.config.resample_ess * len(self.weights):
            self.resample()
        return consistency

    def resample(self) -> None:
        survivors = low_variance_resample(self.weights, self.rng)
        self.particles = self.particles[survivors]
        self.weights = np.full(len(self.particles), 1.0 / len(self.particles))

    def inject_around(self, observed_xy: np.ndarray, share: float) -> None:
        """Sensor resetting: replace a share of the particles by samples around the matches, uniform yaw.

        Done when an observation is inconsistent with the particles: after the global spread only a few
        particles sit near the first match, too few to cover every heading; and a kidnapped filter needs
        hypotheses at the new place.
        """
        count = int(round(share * len(self.particles)))
        if count == 0:
            return
        observed_xy = np.atleast_2d(observed_xy)
        replace = self.rng.choice(len(self.particles), count, replace=False)
        centres = observed_xy[self.rng.integers(0, len(observed_xy), count)]
        self.particles[replace, :2] = centres + self.rng.normal(0.0, self.config.observation_sigma, (count, 2))
        self.particles[replace, 2] = self.rng.uniform(-np.pi, np.pi, count)
        self.weights[replace] = np.median(self.weights)
        self.weights /= np.sum(self.weights)

    def step(self, delta_xy_yaw: tuple[float, float, float] | None, observed_xy: np.ndarray | None) -> Estimate:
        """One frame: predict by odometry, weight by the observation (None: no plausible match), estimate.

        An inconsistent observation injects particles around the matches. A converged filter shrugs off a
        single wrong match, but ``failures_to_lost`` consecutive ones (kidnapping) make it spread globally
        again. A filter still searching never spreads: its particles are spread already, so most observations
        look inconsistent, and resetting it then would throw away the hypotheses it is building.
        """
        if delta_xy_yaw is not None:
            self.predict(*delta_xy_yaw)
        if observed_xy is not None:
            inconsistent = self.update(observed_xy) < self.config.min_consistency
            self.inconsistent_frames = self.inconsistent_frames + 1 if inconsistent else 0
            if not self.converged and inconsistent:
                self.inject_around(observed_xy, self.config.injection_share)
            elif self.inconsistent_frames >= self.config.failures_to_lost:
                self.spread_globally()
        estimate = self.estimate()
        self.frames_below_spread = self.frames_below_spread + 1 if self._tight(estimate) else 0
        position_tight = (
            estimate.weight >= self.config.converged_weight and estimate.spread < self.config.heading_spread
        )
        self.frames_position_tight = self.frames_position_tight + 1 if position_tight else 0
        return estimate

    # --- estimate and convergence ---------------------------------------------------------------

    def estimate(self) -> Estimate:
        """Mean and spread of the dominant mode, not of all particles: while a few per cent of the weight
        sit on another place (particles injected at a wrong match, a surviving alias), the overall mean lies
        between the places and the overall spread stays at hundreds of metres although the truth holds most
        of the weight. The mode: the particles within ``mode_radius`` of the heaviest cell of a grid of that
        size."""
        radius = self.config.mode_radius
        cells = np.floor(self.particles[:, :2] / radius).astype(np.int64)
        _, cell_of = np.unique(cells[:, 0] * (1 << 32) + cells[:, 1], return_inverse=True)
        heaviest = np.argmax(np.bincount(cell_of, weights=self.weights))
        in_cell = cell_of == heaviest
        centre = self.weights[in_cell] @ self.particles[in_cell, :2] / np.sum(self.weights[in_cell])
        members = np.sum((self.particles[:, :2] - centre) ** 2, axis=1) < radius**2
        mode_weight = float(np.sum(self.weights[members]))
        w = self.weights[members] / mode_weight
        particles = self.particles[members]
        mean_xy = w @ particles[:, :2]
        var = w @ (particles[:, :2] - mean_xy) ** 2
        mean_cos, mean_sin = w @ np.cos(particles[:, 2]), w @ np.sin(particles[:, 2])
        resultant = min(np.hypot(mean_cos, mean_sin), 1.0)
        yaw_spread = float(np.sqrt(-2.0 * np.log(max(resultant, 1e-12))))
        return Estimate(
            float(mean_xy[0]), float(mean_xy[1]), float(np.arctan2(mean_sin, mean_cos)), float(np.sqrt(var.sum())),
            yaw_spread, mode_weight,
        )  # fmt: skip

    def _tight(self, estimate: Estimate) -> bool:
        return (
            estimate.weight >= self.config.converged_weight
            and estimate.spread < self.config.converged_spread
            and estimate.yaw_spread < np.radians(self.config.converged_yaw_spread_deg)
        )

    @property
    def converged(self) -> bool:
        """Spread criterion: the dominant mode holds ``converged_weight`` of the weight, its position std is
        below ``converged_spread`` and its circular yaw std below ``converged_yaw_spread_deg``, all for
        ``min_frames`` consecutive frames."""
        return self.frames_below_spread >= self.config.min_frames

    @property
    def position_converged(self) -> bool:
        """The mode's weight above ``converged_weight`` and its position spread below ``heading_spread`` for
        ``heading_min_frames`` frames, whatever the yaw:
        range-only observations pin the place within a few frames, the heading only after enough travel."""
        return self.frames_position_tight >= self.config.heading_min_frames


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
