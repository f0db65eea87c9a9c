"""Scan Context (Kim and Kim 2018): a rings x sectors polar grid of the maximum point height.

The ring key (mean of each ring, rotation invariant) indexes a kd-tree; the full comparison is the
column-shifted distance: 1 - the best, over all sector shifts, mean cosine similarity of the columns that are
non-empty in both descriptors. ``pair_distances`` evaluates it for many pairs at once with FFT
cross-correlations over the sector axis (exact, not an approximation).
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from locnet.azimuth import diamond, pseudo_azimuth

RINGS = 20
SECTORS = 60
MAX_RANGE = 80.0  # metres
HEIGHT_OFFSET = 2.0  # metres added to z so ground points (sensor ~1.73 m up) count as non-empty cells


def scan_context(points: np.ndarray, rings: int = RINGS, sectors: int = SECTORS) -> np.ndarray:
    """(rings, sectors) float32 max height (0: empty cell)."""
    # One compiled pass (numba) instead of ~ten NumPy passes over the ~120k points. float32 throughout: the grid is
    # float32, and float32 resolves a cell boundary at 80 m to ~5 um.
    return _grid(np.asarray(points), rings, np.float32(rings / MAX_RANGE), *_sector_lookup(sectors))


@numba.njit(cache=True)
def _grid(points, rings, ring_scale, sector_starts, lookup):
    grid = np.zeros((rings, len(sector_starts) - 1), np.float32)
    for i in range(len(points)):
        x, y, z = np.float32(points[i, 0]), np.float32(points[i, 1]), np.float32(points[i, 2])
        ring = np.int64(np.sqrt(x * x + y * y) * ring_scale)
        if ring >= rings:  # beyond MAX_RANGE
            continue
        # The last sector starting at or before the point's pseudo-azimuth: the sector where its lookup bin starts,
        # or the next one when a sector starts inside the bin before the point.
        azimuth = diamond(x, y)
        sector = lookup[min(np.int64(azimuth * _BINS_PER_UNIT), _LOOKUP_BINS - 1)]
        if azimuth >= sector_starts[sector + 1]:
            sector += 1
        grid[ring, sector] = max(grid[ring, sector], z + np.float32(HEIGHT_OFFSET), np.float32(0.0))
    return grid


_LOOKUP_BINS = 4096  # bins of the pseudo-azimuth's [0, 4) in the sector lookup
_BINS_PER_UNIT = np.float32(_LOOKUP_BINS / 4)  # a power of two: the bin of a float32 pseudo-azimuth is exact


@functools.cache
def _sector_lookup(sectors: int) -> tuple[np.ndarray, np.ndarray]:
    """The pseudo-azimuth at which each sector starts (sector k spans azimuths [2 pi k, 2 pi (k + 1)) / sectors),
    with a sentinel past the last, and the sector of each of ``_LOOKUP_BINS`` equal bins of the pseudo-azimuth's
    [0, 4) at the bin's start. A bin is narrower than any sector, so at most one sector starts inside it."""
    start = np.arange(sectors) * (2 * np.pi / sectors)
    starts = pseudo_azimuth(np.cos(start).astype(np.float32), np.sin(start).astype(np.float32))
    bin_starts = (np.arange(_LOOKUP_BINS) / _BINS_PER_UNIT).astype(np.float32)
    lookup = np.searchsorted(starts, bin_starts, side="right") - 1
    return np.append(starts, np.float32(np.inf)), lookup.astype(np.int64)


def azimuth_spectrum(descriptor: np.ndarray, harmonics: int) -> np.ndarray:
    """The magnitudes of the first ``harmonics`` terms of each ring's DFT over the sectors, flattened (..., rings *
    harmonics): a column shift of the grid (a yaw of the scan) leaves them unchanged, so Euclidean distances of
    them compare scans at any heading, as the column-shift distance does."""
    grid = np.asarray(descriptor, dtype=np.float32)
    magnitudes = np.abs(np.fft.rfft(grid, axis=-1))[..., :harmonics] / grid.shape[-1]
    return magnitudes.reshape(*grid.shape[:-2], -1).astype(np.float32)


def ring_key(descriptor: np.ndarray) -> np.ndarray:
    return np.asarray(descriptor).mean(axis=-1).astype(np.float32)


def pair_distances(descriptors: np.ndarray, i: np.ndarray, j: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """Column-shift Scan Context distance for the pairs (i, j) of (n, rings, sectors) descriptors."""
    out = np.empty(len(i), dtype=np.float32)
    for s, mean_cos in _shift_similarities(descriptors, i, j, chunk):
        out[s : s + len(mean_cos)] = 1.0 - mean_cos.max(axis=1)
    return out


def yaw_between(query: np.ndarray, match: np.ndarray) -> float:
    """Yaw (rad, [0, 2 pi)) that turns the query scan onto the match scan: the column shift of the best
    alignment (a point at azimuth a in the query lies near a + yaw in the match)."""
    _, mean_cos = next(_shift_similarities(np.stack([query, match]), np.array([0]), np.array([1])))
    return float(np.argmax(mean_cos[0]) * 2 * np.pi / np.shape(query)[-1])


_MMAP_THRESHOLD_BYTES = 128 * 1024  # glibc's default M_MMAP_THRESHOLD


def distances_to(query: np.ndarray, descriptors: np.ndarray) -> np.ndarray:
    """Column-shift distance of one descriptor (rings, sectors) to each of (n, rings, sectors): ``pair_distances``
    of the pairs (query, each), without gathering the query's spectrum once per pair (a re-ranked shortlist). In
    float32 (within ~1e-7 of the float64 ``pair_distances``): a query's shortlist is small and latency counts."""
    spectrum, occupied = _spectra(np.asarray(query)[None], np.float32)
    rings, sectors = np.shape(query)
    # Candidates in chunks whose temporaries stay under glibc's default 128 KiB mmap threshold: until glibc raises
    # it, a larger array is mapped afresh on each call and its pages faulted in (a shortlist of 50: 1.46 ms, not
    # 0.46 ms).
    chunk = max(1, _MMAP_THRESHOLD_BYTES // (rings * (sectors // 2 + 1) * np.dtype(np.complex64).itemsize))
    spectrum, occupied = np.conj(spectrum), np.conj(occupied)
    out = np.empty(len(descriptors), np.float32)
    for s in range(0, len(descriptors), chunk):
        spectra, occupancies = _spectra(descriptors[s : s + chunk], np.float32)
        spectra *= spectrum
        occupancies *= occupied
        similarity = np.fft.irfft(spectra.sum(axis=1), n=sectors, axis=-1)
        both = np.fft.irfft(occupancies, n=sectors, axis=-1)
        out[s : s + len(spectra)] = 1.0 - (similarity / np.maximum(np.rint(both), 1.0)).max(axis=1)
    return out


def _spectra(descriptors: np.ndarray, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Per descriptor: the DFT over the sectors of its unit columns, and of its occupied-column indicator."""
    descriptors = np.asarray(descriptors, dtype=dtype)
    norms = np.sqrt(np.einsum("nrs,nrs->ns", descriptors, descriptors))  # per column
    occupied = norms > 0
    unit = descriptors / np.where(occupied, norms, 1.0)[:, None, :]  # an empty column stays 0
    return np.fft.rfft(unit, axis=-1), np.fft.rfft(occupied.astype(dtype), axis=-1)


def _shift_similarities(descriptors: np.ndarray, i: np.ndarray, j: np.ndarray, chunk: int = 20000):
    """Yields (start, (pairs, sectors) mean cosine similarity at every column shift) for chunks of the pairs."""
    sectors = np.shape(descriptors)[-1]
    spectrum, occupied = _spectra(descriptors)
    for s in range(0, len(i), chunk):
        a, b = i[s : s + chunk], j[s : s + chunk]
        # correlation[k, shift] = sum over columns c of <unit_a[:, c], unit_b[:, c + shift]>
        similarity = np.fft.irfft((np.conj(spectrum[a]) * spectrum[b]).sum(axis=1), n=sectors, axis=-1)
        both = np.fft.irfft(np.conj(occupied[a]) * occupied[b], n=sectors, axis=-1)
        yield s, similarity / np.maximum(np.rint(both), 1.0)


def distance(a: np.ndarray, b: np.ndarray) -> float:
    """Column-shift distance of two descriptors (direct loop over shifts; the reference for ``pair_distances``)."""
    best = -np.inf
    for shift in range(a.shape[1]):
        rolled = np.roll(b, -shift, axis=1)
        na, nb = np.linalg.norm(a, axis=0), np.linalg.norm(rolled, axis=0)
        both = (na > 0) & (nb > 0)
        if both.any():
            cos = (a[:, both] * rolled[:, both]).sum(axis=0) / (na[both] * nb[both])
            best = max(best, cos.mean())
    return 1.0 - best if np.isfinite(best) else 1.0
