"""LocNet configuration sections (representation, model, training)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Section(BaseModel):
    """A config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class RepresentationConfig(Section):
    """Ring histograms as in the paper (Sec. III-A) with the authors' front-end defaults."""

    buckets: int = Field(80, description="b: histogram buckets per ring")
    d_min: float = Field(0.01, description="lower edge of the consecutive-point 2D distance range, metres")
    d_max: float = Field(0.41, description="upper edge (exclusive), metres; [1, 41) cm in 0.5 cm buckets")
    z_min: float = Field(-3.0, description="points below this height (sensor frame, metres) are dropped")
    rings: int = Field(64, description="N: rows of the image; scans with fewer rings are zero-padded")


class ModelConfig(Section):
    """Siamese branch: conv 5x5 -> pool 2 -> conv 5x5 -> pool 2 -> FC -> fingerprint.

    The authors used 50 and 100 channels; the defaults are 16 and 32 so that training fits a 2-core CPU budget
    (~6x fewer multiply-adds, measured: 8.1 s vs 46 s per 512-image training step). Set 50/100 for the paper's.
    """

    fingerprint_dim: int = Field(20, description="d: fingerprint dimension")
    conv1_channels: int = Field(16, description="the paper: 50")
    conv2_channels: int = Field(32, description="the paper: 100")
    hidden: int = Field(0, description="optional hidden FC width before the fingerprint (0: none)")
    input_scale: float = Field(
        100.0, description="images are multiplied by this first: bucket shares are ~0.01, O(1) inputs learn faster"
    )


class TrainConfig(Section):
    margin: float = Field(12.0, description="contrastive-loss margin m (12 for KITTI in the paper)")
    positive_radius: float = Field(3.0, description="pairs closer than this (metres) are positives")
    negative_radius: float = Field(20.0, description="pairs farther than this (metres) are negatives")
    negatives_per_positive: float = Field(2.5, description="the paper's ~1:2.5 positive:negative ratio")
    max_positives: int = Field(11000, description="positive pairs kept at most (the paper: 11000)")
    epochs: int = Field(8, description="passes over the mined positive pairs")
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 1e-5
    validation_fraction: float = 0.1
    seed: int = 0
    threads: int = Field(2, description="torch CPU threads")
