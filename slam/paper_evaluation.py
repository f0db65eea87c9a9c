"""The paper's place-recognition evaluation (Sec. IV-B, IV-C) on simulated scans along real KITTI trajectories.

Protocol (documented choices):
- Drives: the simulator's worlds around the real KITTI ground-truth trajectories 00/02/05/06/08 (each sensor of
  ``eval.sensors``: HDL-64, then VLP-16; session 0, world seed ``eval.seed``), every ``eval.frame_step``-th scan.
  Training used other worlds.
- World families (``eval.worlds``): every table is computed on the training family (``town``: the generator
  the weights were trained and the defaults tuned on, other seeds) and on the held-out family (``heldout``:
  a differently built world that no training or tuning run touches); the gap between the two is reported. The routes
  keep KITTI's x, y and heading; heights agree at revisits and the sensor sits level on the simulated road
  (``slam.sim.routes``): with KITTI's raw heights and attitude, revisits of 02 and 08 saw different worlds.
- Table I (the first sensor's 00) / II: exhaustive matching of all scan pairs of one drive except those closer
  in time than ``eval.exclude_window_s``; a pair is a true match when the poses are within p metres; a pair is
  predicted a match when D_W <= tau; F1max over all tau. Scan Context uses its own column-shift distance, the other
  methods the Euclidean distance of their fingerprints. The learned methods read the cached ring histograms (of
  the representation their weights were trained on) and Scan Context grids, so they need no simulation of their
  own.
- YQ21-like column: map = session 0, queries = session 1 of trajectory 00 with ``eval.cross_session_sensor``
  (VLP-16); all query x map pairs are compared (different drives: no time window).
- Fig. 4: map = session 0, queries = session 1 of 00 (HDL-64). A query is localized when its nearest map
  fingerprint lies within ``eval.localization_p`` metres; for every start scan we measure the distance
  travelled until the first localized query, and plot the share of starts localized within x metres.
"""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locnet.config import RepresentationConfig
from locnet.evaluate import (
    HANDCRAFTED,
    LABELS,
    cross_session_distances,
    image_key,
    localization_probability,
    within_drive_curves,
)
from locnet.inference import LocNetFingerprinter, load_fingerprinter
from locnet.metrics import precision_recall
from slam.fingerprints import frame_representation
from slam.representation_cache import DEFAULT_CACHE
from slam.sim.routes import load_route
from slam.sim.simulate import SIM_VERSION, DriveSimulator


@dataclass(frozen=True)
class Drive:
    route: str
    sensor: str
    session: int
    seed: int
    step: int
    world: str = "town"

    @property
    def name(self) -> str:
        family = "" if self.world == "town" else f"-{self.world}"  # town caches keep their names
        return f"{self.route}-{self.sensor}-s{self.session}-seed{self.seed}-step{self.step}{family}"


def drive_descriptors(drive: Drive, representations: list[RepresentationConfig], cache_dir: Path,
                      on_scan: Callable[[int, int], None] | None = None) -> dict:  # fmt: skip
    """Simulate ``drive`` once and cache, per scan, the pose, every baseline descriptor and the ring-histogram
    image of each of ``representations`` (column ``image_key``). A representation the cache lacks is added by
    simulating the drive again: the simulator gives the same scans."""
    route = load_route(drive.route)
    # The route's poses are part of the key: a corrected trajectory must not reuse scans of the old one.
    key = hashlib.sha1(json.dumps([drive.name, SIM_VERSION]).encode() + route.poses.tobytes())
    path = Path(cache_dir) / "eval" / f"{drive.name}-{key.hexdigest()[:12]}.npz"
    cached = dict(np.load(path)) if path.is_file() else {}
    missing = {image_key(r): r for r in representations if image_key(r) not in cached}
    if cached and not missing:
        return cached
    simulator = DriveSimulator(route.poses, drive.sensor, drive.session, drive.seed, route.stamps, world=drive.world)
    indices = np.arange(0, len(route), drive.step)
    describers = {} if cached else HANDCRAFTED
    columns: dict[str, list] = {k: [] for k in [*missing, *describers]}
    for k, index in enumerate(indices):
        frame = simulator.scan(int(index))
        for column, representation in missing.items():
            columns[column].append(frame_representation(frame, representation))
        for method, describe in describers.items():
            columns[method].append(describe(frame.points))
        if on_scan:
            on_scan(k + 1, len(indices))
    out = cached | {m: np.stack(v) for m, v in columns.items()}
    out.setdefault("positions", simulator.poses[indices, :3, 3])
    out.setdefault("stamps", simulator.stamps[indices])
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.stem + ".partial.npz")
    np.savez_compressed(partial, **out)
    partial.rename(path)
    return out


@dataclass
class EvaluationResult:
    table1: dict  # method -> {p: F1max} on 00
    table2: dict  # method -> {column: F1max at p = 3 m}
    curves: dict  # (column, method) -> PRCurve at p = 3 m
    localization: dict  # method -> (x, probability, share of localized queries)
    scans: dict  # column -> number of scans


class Evaluation:
    """The paper's evaluation as a recipe: simulate (cached) -> describe -> match -> tables and figures."""

    def __init__(self, config, weights: Path | None = None, cache_dir: Path | None = None,
                 pp_weights: Path | None = None):  # fmt: skip
        """``weights``: LocNet's, ``pp_weights``: LocNet++'s, and so locnet++sc's and locnet++rerank's (None: the
        shipped ones)."""
        self.config = config
        self.eval = config.eval
        self.cache_dir = Path(cache_dir or DEFAULT_CACHE)
        learned = {"locnet": weights, "locnet++": pp_weights, "locnet++sc": pp_weights, "locnet++rerank": pp_weights}
        self.fingerprinters = {
            m: load_fingerprinter(m, learned.get(m), config.train.threads) for m in self.eval.methods
        }
        # Each learned method reads the images of the representation its weights were trained on.
        learned_representations = {
            image_key(fp.representation): fp.representation
            for fp in self.fingerprinters.values()
            if isinstance(fp, LocNetFingerprinter)
        }
        self.representations = list(learned_representations.values())

    def drive(self, world: str, route: str, sensor: str = "hdl64", session: int = 0, on_scan=None) -> dict:
        return drive_descriptors(Drive(route, sensor, session, self.eval.seed, self.eval.frame_step, world),
                                 self.representations, self.cache_dir, on_scan)  # fmt: skip

    def run(self, on_stage: Callable[[str], Callable | None] = lambda name: None) -> dict[str, EvaluationResult]:
        """One result per world family of ``eval.worlds``, in that order."""
        return {world: self._run_family(world, on_stage) for world in self.eval.worlds}

    def _run_family(self, world: str, on_stage) -> EvaluationResult:
        e = self.eval
        three = 3.0
        result = EvaluationResult({}, {}, {}, {}, {})
        distances = sorted(set(e.distances) | {three})
        for sensor in e.sensors:
            for sequence in e.sequences:
                column = within_drive_column(sequence, sensor, e)
                data = self.drive(world, f"kitti{sequence}", sensor,
                                  on_scan=on_stage(f"simulate {world} kitti{sequence} {sensor} s0"))  # fmt: skip
                result.scans[column] = len(data["stamps"])
                for method, fp in self.fingerprinters.items():
                    curves = within_drive_curves(fp, method, data, distances, e.exclude_window_s)
                    if sequence == "00" and sensor == e.sensors[0]:
                        result.table1[method] = {p: curves[p].f1max for p in e.distances}
                    result.table2.setdefault(method, {})[column] = curves[three].f1max
                    result.curves[(column, method)] = curves[three]
        if "00" in e.sequences:
            self._cross_session(world, result, on_stage)
        return result

    def _cross_session(self, world: str, result: EvaluationResult, on_stage) -> None:
        e = self.eval
        column = f"00 {e.cross_session_sensor} s0/s1"
        settings = [(e.cross_session_sensor, column), ("hdl64", None)]
        for sensor, name in settings:
            map_data = self.drive(world, "kitti00", sensor, 0, on_stage(f"simulate {world} kitti00 {sensor} s0"))
            query_data = self.drive(world, "kitti00", sensor, 1, on_stage(f"simulate {world} kitti00 {sensor} s1"))
            metric = np.linalg.norm(query_data["positions"][:, None, :] - map_data["positions"][None, :, :], axis=2)
            for method, fp in self.fingerprinters.items():
                d = cross_session_distances(fp, method, map_data, query_data)
                if name:  # the YQ21-like column of Table II
                    curve = precision_recall(d.ravel(), metric.ravel() <= 3.0)
                    result.table2[method][name] = curve.f1max
                    result.curves[(name, method)] = curve
                    result.scans[name] = len(query_data["stamps"])
                else:  # Fig. 4 on 00 (HDL-64)
                    result.localization[method] = localization_probability(
                        d, map_data["positions"], query_data["positions"], e.localization_p
                    )


def within_drive_column(sequence: str, sensor: str, e) -> str:
    """Table II's column of one drive: "Seq 00" for the first of ``eval.sensors``, "Seq 00 vlp16" for the others."""
    return f"Seq {sequence}" if sensor == e.sensors[0] else f"Seq {sequence} {sensor}"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


FAMILY_TITLES = {
    "town": "training family (`town` generator: the weights' training worlds and the tuning runs; other seeds)",
    "heldout": "held-out family (`heldout` generator: never used for training or tuning)",
}


def _family_tables(result: EvaluationResult, e, default_method: str) -> str:
    methods = list(result.table2)
    t1 = markdown_table(["Methods"] + [f"p={p:g}m" for p in e.distances],
                        [[LABELS[m]] + [f"{result.table1[m][p]:.3f}" for p in e.distances] for m in result.table1])  # fmt: skip
    columns = list(next(iter(result.table2.values())))
    t2 = markdown_table(
        ["Methods"] + columns, [[LABELS[m]] + [f"{result.table2[m][c]:.3f}" for c in columns] for m in methods]
    )
    claims = claims_table(result, default_method)
    return (f"**Table I** F1max on simulated 00 ({e.sensors[0]}, every {e.frame_step}th scan) with different p\n\n"
            f"{t1}\n\n**Table II** F1max at p = 3 m\n\n{t2}\n" + (f"\n{claims}\n" if claims else ""))  # fmt: skip


PAPER_LOCNET_OVER_FAST_HISTOGRAM = 1.28  # the paper's Table II: LocNet's F1max over Fast Histogram's


def claims_table(result: EvaluationResult, default_method: str) -> str:
    """Per column of Table II: the paper's LocNet over Fast Histogram (the paper's claim: at least 1.28x) and the
    default fingerprint's F1max minus Scan Context's (the one to beat), for the methods the run has."""
    t2 = result.table2
    columns = list(next(iter(t2.values()))) if t2 else []
    rows = []
    if "locnet" in t2 and "fast-histogram" in t2:
        ratios = [
            f"{t2['locnet'][c] / t2['fast-histogram'][c]:.2f}x" if t2["fast-histogram"][c] else "-" for c in columns
        ]
        rows.append([f"LocNet / Fast Histogram (paper: >= {PAPER_LOCNET_OVER_FAST_HISTOGRAM:g}x)"] + ratios)
    if default_method in t2 and "scan-context" in t2 and default_method != "scan-context":
        rows.append([f"default ({LABELS[default_method]}) - Scan Context"]
                    + [f"{t2[default_method][c] - t2['scan-context'][c]:+.3f}" for c in columns])  # fmt: skip
    if not rows:
        return ""
    return "**Claims** per column of Table II\n\n" + markdown_table(["Claim"] + columns, rows)


def gap_table(results: dict[str, EvaluationResult], training: str = "town", held_out: str = "heldout") -> str:
    """Table II on the held-out family next to the training family: "held-out (training, held-out - training)"."""
    train, test = results[training].table2, results[held_out].table2
    columns = list(next(iter(test.values())))
    rows = [[LABELS[m]] + [f"{test[m][c]:.3f} ({train[m][c]:.3f}, {test[m][c] - train[m][c]:+.3f})" for c in columns]
            for m in test]  # fmt: skip
    return (
        "**Table II, held-out vs training family** F1max at p = 3 m: held-out (training, difference)\n\n"
        + markdown_table(["Methods"] + columns, rows)
        + "\n"
    )


def _plot_pr(result: EvaluationResult, path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    columns = list(next(iter(result.table2.values())))
    fig, axes = plt.subplots(1, len(columns), figsize=(4 * len(columns), 4), squeeze=False)
    for ax, column in zip(axes[0], columns):
        for m in result.table2:
            curve = result.curves[(column, m)]
            ax.plot(curve.recall, curve.precision, label=f"{LABELS[m]} (F1max {curve.f1max:.2f})")
        ax.set(title=f"{title}: {column}, p = 3 m", xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _localization_section(result: EvaluationResult, e, path: Path, title: str) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for m, (x, prob, share) in result.localization.items():
        ax.plot(x, 100 * prob, label=f"{LABELS[m]} ({100 * share:.0f}% of queries localized)")
    ax.set(xlabel="distance travelled (m)", ylabel="localization probability (%)", ylim=(0, 101),
           title=f"{title}: map 00 (s0) from s1, success within {e.localization_p:g} m")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    rows = [[LABELS[m], *(f"{100 * prob[np.searchsorted(x, d)]:.1f}%" for d in (0, 5, 10, 20))]
            for m, (x, prob, _) in result.localization.items()]  # fmt: skip
    return (
        "**Fig. 4** localization probability after travelling x m\n\n"
        + markdown_table(["Methods", "0 m", "5 m", "10 m", "20 m"], rows)
        + f"\n\n![localization]({path.name})\n"
    )


def write_outputs(results: dict[str, EvaluationResult], config, out: Path, seconds: dict) -> dict[str, Path]:
    """tables.md, results.csv, pr_curves_WORLD.png, localization_WORLD.png and report.md under ``out``."""
    import matplotlib

    matplotlib.use("Agg")

    out.mkdir(parents=True, exist_ok=True)
    e = config.eval
    paths: dict[str, Path] = {}
    tables, sections = [], []
    for world, result in results.items():
        heading = f"## {FAMILY_TITLES.get(world, world)}"
        family_tables = _family_tables(result, e, config.map.fingerprint_method)
        tables.append(f"{heading}\n\n{family_tables}")
        paths[f"pr_{world}"] = _plot_pr(result, out / f"pr_curves_{world}.png", world)
        fig4 = ""
        if result.localization:
            paths[f"localization_{world}"] = out / f"localization_{world}.png"
            fig4 = _localization_section(result, e, paths[f"localization_{world}"], world)
        scans = ", ".join(f"{k}: {v}" for k, v in result.scans.items())
        sections.append(f"{heading}\n\nScans per setting: {scans}.\n\n{family_tables}\n"
                        f"![precision-recall](pr_curves_{world}.png)\n\n{fig4}")  # fmt: skip
    if "town" in results and "heldout" in results:
        tables.append(gap_table(results))
        sections.insert(0, gap_table(results))
    (out / "tables.md").write_text("\n".join(tables))
    paths["tables"] = out / "tables.md"
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["world", "table", "method", "setting", "p_m", "f1max"])
        for world, result in results.items():
            for m, row in result.table1.items():
                writer.writerows([[world, "I", m, "Seq 00", p, f"{v:.4f}"] for p, v in row.items()])
            for m, row in result.table2.items():
                writer.writerows([[world, "II", m, c, 3.0, f"{v:.4f}"] for c, v in row.items()])
    paths["csv"] = out / "results.csv"
    timing = ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items())
    report = f"# LocNet evaluation\n\n{(__doc__ or '').strip()}\n\nTimings: {timing}.\n\n" + "\n".join(sections)
    (out / "report.md").write_text(report)
    paths["report"] = out / "report.md"
    return paths
