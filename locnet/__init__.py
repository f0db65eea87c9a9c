"""LocNet: rotation-invariant ring histograms and a siamese CNN that turns them into fingerprints."""

__version__ = "0.1.0"
