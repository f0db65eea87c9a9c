"""LocNet configuration sections (representation, model, training)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Section(BaseModel):
    """A config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class RepresentationConfig(Section):
    """Ring histograms as in the paper (Sec. III-A) with the authors' front-end defaults."""

    buckets: int = Field(80, description="b: histogram buckets per ring")
    d_min: float = Field(0.01, description="lower edge of the range of 2D distances between consecutive points (m)")
    d_max: float = Field(0.41, description="upper edge of that range, exclusive (m)")
    z_min: float = Field(-3.0, description="points below this height in the sensor frame are dropped (m)")
    rings: int = Field(
        64,
        description="N: rows of the image, the top first; with ring_rows=beam rows a scan lacks stay zero and rings >= N are dropped",
    )
    ring_rows: Literal["beam", "elevation"] = Field(
        "beam",
        description="beam: row k is ring k, ring 0 the top beam (the paper); elevation: the rows span elevation_top_deg"
        " to elevation_bottom_deg in equal steps and each ring goes to the row of its mean elevation, so that every"
        " sensor's rings land on the rows of their angle (rings sharing a row are pooled; an empty row takes the"
        " nearest ring within elevation_fill_deg)",
    )
    elevation_top_deg: float = Field(15.0, description="ring_rows=elevation: upper edge of the top row (deg)")
    elevation_bottom_deg: float = Field(-25.0, description="ring_rows=elevation: lower edge of the bottom row (deg)")
    elevation_fill_deg: float = Field(
        1.5, description="ring_rows=elevation: an empty row takes the nearest ring within this angle of its centre"
    )

    @model_validator(mode="after")
    def _elevation_span(self):
        if self.elevation_top_deg <= self.elevation_bottom_deg:
            raise ValueError("elevation_top_deg must be above elevation_bottom_deg")
        return self


class ModelConfig(Section):
    """Siamese branch: conv 5x5 -> pool 2 -> conv 5x5 -> pool 2 -> FC -> fingerprint.

    The paper uses 50 and 100 channels; the defaults are 16 and 32, small enough to train on a few CPU cores.
    ``locnet++`` (``locnet.model.LocNetPP``) uses the same channel counts for 1D convolutions of the histograms
    and adds a polar branch on the Scan Context grid.
    """

    method: Literal["locnet", "locnet++"] = Field(
        "locnet", description="locnet: the paper's branch; locnet++: ring histograms plus a polar-grid branch"
    )
    fingerprint_dim: int = Field(20, description="d: fingerprint dimension")
    conv1_channels: int = Field(16, description="channels of the first convolution (the paper: 50)")
    conv2_channels: int = Field(32, description="channels of the second convolution (the paper: 100)")
    hidden: int = Field(0, description="width of a hidden FC layer before the fingerprint (0: none)")
    input_scale: float = Field(100.0, description="the images are multiplied by this first, to O(1) bucket shares")
    polar_channels: int = Field(32, description="locnet++: channels of the polar branch's first convolution")
    polar_frequencies: int = Field(
        0, description="locnet++: also the magnitudes of the first this many azimuth frequencies (0: max, mean only)"
    )
    polar_scale: float = Field(0.25, description="locnet++: the polar grid's heights (m) are multiplied by this first")


class AugmentConfig(Section):
    """Random changes to a training scan's points before its representation (domain randomization).

    Each training scan is kept as simulated and ``copies`` more times with its own draw of every change below.
    """

    copies: int = Field(0, description="augmented copies of each training scan besides the clean one (0: none)")
    range_noise: float = Field(0.03, description="sigma of the Gaussian noise added to each point's range (m)")
    point_dropout: float = Field(0.3, description="at most this share of points is dropped at random")
    ring_dropout: float = Field(0.1, description="each ring is dropped with this probability")
    sector_probability: float = Field(0.5, description="probability that an azimuth sector is missing (occlusion)")
    sector_max_deg: float = Field(60.0, description="largest missing azimuth sector (deg)")
    tilt_deg: float = Field(2.0, description="pitch and roll drawn uniformly within +- this (deg)")
    height_shift: float = Field(0.3, description="mount height shift drawn uniformly within +- this (m)")
    random_yaw: bool = Field(True, description="turn each copy by a random heading (the polar grid's sectors move)")


class TrainConfig(Section):
    margin: float = Field(12.0, description="contrastive-loss margin m on the fingerprint distance (the paper: 12)")
    positive_radius: float = Field(3.0, description="scans closer than this are positive pairs (m)")
    negative_radius: float = Field(20.0, description="scans farther apart than this are negative pairs (m)")
    negatives_per_positive: float = Field(2.5, description="negative pairs per positive pair (the paper: ~2.5)")
    max_positives: int = Field(11000, description="positive pairs kept at most (the paper: 11000)")
    epochs: int = Field(8, description="passes over the mined positive pairs")
    batch_size: int = Field(256, description="pairs per training step, positive and negative")
    learning_rate: float = Field(1e-3, description="Adam learning rate")
    weight_decay: float = Field(1e-5, description="Adam weight decay")
    validation_fraction: float = Field(0.1, description="share of each drive held out for validation (its end)")
    seed: int = Field(0, description="seed of pair mining, weight initialization and batch order")
    threads: int = Field(2, description="torch CPU threads")
    hard_negatives: float = Field(
        0.0, description="share of each step's negatives taken as the closest in fingerprint space (0: all random)"
    )
    augment: AugmentConfig = AugmentConfig()
