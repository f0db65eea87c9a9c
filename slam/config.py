"""Pipeline configuration: one pydantic section per stage, loaded from and dumped to YAML.

Derived defaults are filled in one place (``PipelineConfig.finalize``). Every run writes the config it
used next to its results (``save_config``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import Field, field_validator

from locnet.config import ModelConfig, RepresentationConfig, Section, TrainConfig
from locnet.index import FAISS_HINT, faiss_available

IndexBackend = Literal["kdtree", "faiss", "hnsw", "auto"]
INDEX_BACKEND_HELP = (
    "fingerprint index: kdtree (exact) | faiss (exact) | hnsw (approximate, for very large maps) | auto (with "
    "faiss installed: hnsw for large maps, faiss for long fingerprints such as locnet++sc's, else kdtree); faiss and "
    "hnsw need faiss-cpu"
)


def _index_backend_installed(backend: str) -> str:
    """A backend that needs faiss fails when the config is read, not in the middle of a run."""
    if backend in ("faiss", "hnsw") and not faiss_available():
        raise ValueError(f"index backend {backend!r} needs faiss-cpu: {FAISS_HINT}")
    return backend


class DataConfig(Section):
    min_points: int = Field(100, description="a scan with fewer valid points than this is a bad frame")
    on_bad_frame: Literal["error", "skip"] = Field(
        "error", description="on a bad frame: error stops the run naming it; skip logs it and goes on"
    )
    min_range: float = Field(0.5, description="points closer than this to the sensor are dropped (m)")
    max_range: float = Field(100.0, description="points farther than this from the sensor are dropped (m)")
    topic: str | None = Field(None, description="ROS bags: the PointCloud2 topic to read (None: the bag's only one)")
    frame_period: float = Field(0.1, description="time between frames where the log has no timestamps (s)")


class SimConfig(Section):
    route: str = Field("town", description="town, procedural:SEED, kittiXX, or a KITTI/TUM trajectory file")
    world: Literal["town", "heldout"] = Field(
        "town", description="world family: town (training and tuning) | heldout (evaluation only, never train on it)"
    )
    sensor: Literal["hdl64", "hdl64-5hz", "vlp16", "os1-128"] = Field("hdl64", description="simulated LiDAR")
    session: int = Field(0, description="0: the mapping drive; k > 0: a later drive of the same world, with changes")
    seed: int = Field(0, description="world seed: the same seed builds the same world")
    frame_spacing: float = Field(0.0, description="resample the route every this many metres (0: keep its poses)")
    lateral_offset: float = Field(0.3, description="sessions k > 0 drive at most this far beside the route (m)")


class OdometryConfig(Section):
    """KISS-ICP settings (their names); ``max_range``/``min_range`` come from ``data``."""

    voxel_size: float | None = Field(None, description="KISS-ICP local-map voxel size (m); None: data.max_range / 100")
    max_points_per_voxel: int = Field(20, description="KISS-ICP: points kept per local-map voxel")
    initial_threshold: float = Field(2.0, description="KISS-ICP: first correspondence threshold (m)")
    min_motion_th: float = Field(0.1, description="KISS-ICP: motion that updates the adaptive threshold, at least (m)")
    threshold_range: float | None = Field(
        30.0,
        gt=0.0,
        description="KISS-ICP adaptive threshold: the range at which a model deviation's rotation is measured (m); "
        "None: data.max_range",
    )
    deskew: bool = Field(True, description="undo the motion within each sweep where the log has per-point times")
    deskew_refine_deg: float | None = Field(
        None,
        gt=0.0,
        description="after a frame whose registration turned this much (deg) away from the constant-velocity guess, "
        "the next is deskewed with its own motion, registered once beforehand (None: never, the default; at 1.0 it "
        "helped some 5 Hz drives and hurt others, see docs/benchmarks.md)",
    )
    start_frames: int = Field(
        4,
        ge=0,
        description="a drive that starts in motion: its first this many frames are registered once beforehand and "
        "odometry starts with the motion they end with (0: start from standing still, as KISS-ICP)",
    )
    start_map_frames: int = Field(
        0,
        ge=0,
        description="instead, this many first frames are registered beforehand, the first half again backwards against "
        "the second half's map, and odometry starts from that map and motion (0: off, the default; at 40 it mended "
        "a 3.6 m start-up error of the training family's KITTI 00 stretch but made the demo's map worse, see "
        "docs/benchmarks.md)",
    )
    max_threads: int = Field(
        0, ge=0, description="KISS-ICP registration threads, at most (0: every core; map-batch sets it per worker)"
    )
    stamp_gap_factor: float = Field(
        1.5, gt=1.0, description="a frame this many median frame periods after the previous one: dropped frames"
    )
    min_horizontal_constraint: float = Field(
        0.02,
        ge=0.0,
        description="featureless scan below this: the smaller eigenvalue of its normals' horizontal scatter (0 to 0.5)",
    )
    # Odometry jumps: frame-to-frame motion beyond any vehicle's (KISS-ICP lost track), reported as warnings.
    max_speed: float = Field(50.0, gt=0.0, description="odometry faster than this between two frames is a jump (m/s)")
    max_acceleration: float = Field(
        50.0, gt=0.0, description="... or a velocity change between consecutive frames faster than this (m/s^2)"
    )
    max_rotation_rate_deg: float = Field(180.0, gt=0.0, description="... or a rotation faster than this (deg/s)")
    match_distance: float = Field(
        1.0, gt=0.0, description="a scan point farther than this from the previous scan is unmatched (m)"
    )
    max_unmatched_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="a larger share of unmatched points (voxelized scan): registration failed"
    )
    # Rescue: a registration that fits the previous scan poorly is retried from other initial guesses (no motion,
    # the last good velocity over the real frame interval, yaw steps around the constant-velocity guess).
    rescue: bool = Field(True, description="retry poorly fitting registrations from other initial guesses")
    # 0.25 chosen on the training town at 2.5 Hz (every 4th frame): 0.20-0.275 all mend its corners, 0.30 and 0.35
    # do not; at 10 and 5 Hz the training logs never come near it (docs/benchmarks.md).
    rescue_unmatched_fraction: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="retry when more of the scan than this lands farther than match_distance from the previous scan "
        "and from KISS-ICP's local map",
    )
    rescue_yaw_step_deg: float = Field(5.0, gt=0.0, description="yaw offsets tried: multiples of this (degrees) ...")
    rescue_yaw_steps: int = Field(
        3, ge=0, description="... up to this many on each side of the constant-velocity guess"
    )
    rescue_min_improvement: float = Field(
        0.05,
        ge=0.0,
        description="an alternative replaces the constant-velocity result when it leaves this much less of the scan "
        "unmatched by KISS-ICP's local map (and no more than max_unmatched_fraction)",
    )
    rescue_start_speeds: list[float] = Field(
        [5.0, 10.0, 15.0, 20.0, 25.0, 30.0],
        description="forward speeds (m/s, along the sensor's x axis) also tried while no frame has yet registered "
        "well: a log that starts while driving, whose first frames a start from standing still misses by the "
        "distance driven between them (at 2.5 Hz and 11.5 m/s, 4.6 m: beyond ICP's reach)",
    )


class KeyframeConfig(Section):
    distance: float = Field(3.0, description="a new keyframe after this much travel (m)")
    rotation_deg: float = Field(15.0, description="... or this much rotation (deg)")
    submap_frames: int = Field(5, description="scans accumulated into each keyframe's local submap")
    submap_voxel: float = Field(0.5, description="voxel size of the submaps (m)")
    submap_max_range: float = Field(50.0, description="scan points farther than this stay out of submaps (m)")


class LoopConfig(Section):
    exclude_recent_distance: float = Field(
        30.0, description="keyframes within this travelled distance of the query are not candidates (m)"
    )
    top_k: int = Field(5, description="nearest fingerprints looked up per keyframe")
    max_fingerprint_distance: float | None = Field(
        None, description="farther fingerprints are no candidates; None: the weights' calibrated threshold"
    )
    max_verifications: int = Field(3, description="candidates ICP-verified per keyframe, nearest fingerprints first")
    min_loop_interval: int = Field(3, description="keyframes that pass after an accepted loop before the next search")
    index_backend: IndexBackend = Field("kdtree", description=INDEX_BACKEND_HELP)

    installed_backend = field_validator("index_backend")(_index_backend_installed)


class VerificationConfig(Section):
    background: bool = Field(
        False,
        description="verify loop candidates on a worker thread while odometry goes on; a loop enters the graph when "
        "its verdict arrives (false: on the frame loop, at the keyframe)",
    )
    yaw_steps: int = Field(
        36, description="yaws scored by the coarse search before ICP (fingerprints carry no heading)"
    )
    yaw_hypotheses: int = Field(2, description="best coarse yaws refined by ICP")
    coarse_samples: int = Field(2000, description="query points scored per coarse yaw")
    coarse_radius: float = Field(2.0, description="neighbour radius of the coarse yaw score and the first ICP pass (m)")
    icp_method: Literal["point_to_plane", "gicp"] = Field("point_to_plane", description="ICP variant")
    icp_iterations: int = Field(20, description="ICP iterations per pass, at most")
    max_correspondence: float = Field(0.5, description="correspondence radius of the final ICP pass and of fitness (m)")
    normal_radius: float = Field(1.5, description="neighbourhood radius of the submap normals (m)")
    ground_threshold: float = Field(
        0.2, description="points this close to the dominant horizontal plane are ground, left out of scoring (m)"
    )
    min_fitness: float = Field(0.5, description="share of query points with a correspondence after ICP, at least")
    max_rmse: float = Field(0.3, description="inlier RMSE after ICP, at most (m)")
    max_odometry_disagreement: float = Field(
        0.05, description="a loop may disagree with odometry by at most this share of the travel between its keyframes"
    )
    odometry_slack: float = Field(2.0, description="... plus this much (m)")
    heading_slack_deg: float = Field(
        15.0, description="a loop may turn the query away from odometry's heading by at most this (deg) ..."
    )
    heading_drift_deg_per_m: float = Field(0.02, description="... plus this per metre travelled between its keyframes")
    max_loop_offset: float = Field(10.0, description="registered offset between the two keyframes, at most (m)")
    max_deskew_error_deg: float | None = Field(
        3.5,
        gt=0.0,
        description="a candidate whose query or match submap holds a scan deskewed with a rotation this far (deg) "
        "from the one registration found (a sharp turn's onset bends such submaps) is rejected before ICP "
        "(None: no such gate)",
    )
    stability_shift: float = Field(
        1.5, description="ICP is restarted from the result shifted this far in 4 directions (m)"
    )
    stability_yaw_deg: float = Field(10.0, description="... and turned by +- this (deg)")
    stability_tolerance: float = Field(0.2, description="every restart must end within this of the result (m) ...")
    stability_tolerance_deg: float = Field(1.0, description="... and this (deg)")


class GraphConfig(Section):
    odometry_sigma_t: float = Field(0.05, description="odometry edge noise, translation (m)")
    odometry_sigma_r_deg: float = Field(0.5, description="odometry edge noise, rotation (deg)")
    loop_sigma_t: float = Field(0.2, description="loop edge noise, translation (m)")
    loop_sigma_r_deg: float = Field(1.0, description="loop edge noise, rotation (deg)")
    robust_kernel: Literal["cauchy", "huber", "none"] = Field("cauchy", description="robust kernel on loop edges")
    robust_k: float = Field(
        15.0, description="loop residual (in loop sigmas) where the robust kernel / GNC stops trusting a loop"
    )
    batch_optimizer: Literal["lm", "gnc"] = Field(
        "lm",
        description="final batch optimizer: lm (Levenberg-Marquardt, robust kernel) or gnc (graduated non-convexity)",
    )
    prune_residual_m: float | None = Field(
        1.0,
        gt=0,
        description="after the final optimization, a loop the optimized map disagrees with by more than this (m) "
        "... (null: keep every loop)",
    )
    prune_residual_deg: float = Field(
        3.0,
        gt=0,
        description="... or by more than this (deg) is dropped, the worst first, and the graph optimized again",
    )


class StartRepairConfig(Section):
    """The drive's first frames registered again at the end of mapping (``slam.start_repair``)."""

    # 4 s against keyframes 2-8 s later and the 0.15 m gate: chosen on the training family (docs/benchmarks.md).
    seconds: float = Field(
        0.0,
        ge=0.0,
        description="frames within this many seconds of the first are registered again (0: off, the default for now; "
        "4 is the setting chosen, see docs/benchmarks.md)",
    )
    target_after: float = Field(
        2.0, ge=0.0, description="... against the submaps of the keyframes from this many seconds after each frame"
    )
    target_span: float = Field(6.0, gt=0.0, description="... to this many seconds after that")
    max_correspondence: float = Field(1.0, gt=0.0, description="ICP correspondence distance (m)")
    icp_iterations: int = Field(50, ge=1, description="ICP iterations at most")
    min_fitness: float = Field(
        0.5, ge=0.0, le=1.0, description="a frame takes the pose found when this share of its scan has a match"
    )
    min_median_shift: float = Field(
        0.15,
        ge=0.0,
        description="... and only when the start's frames moved by more than this from their odometry poses, median (m)",
    )


class QualityConfig(Section):
    """Map quality without ground truth (``slam.map_quality``), computed after the final optimization."""

    pair_radius: float = Field(6.0, gt=0, description="keyframes this close in the optimized map overlap (m) ...")
    min_separation: float = Field(
        30.0, ge=0, description="... and are a revisit when at least this much travel separates them (m)"
    )
    max_pairs: int = Field(200, ge=0, description="revisit pairs scored, at most (spread evenly along the drive)")
    voxel: float = Field(1.0, gt=0, description="voxel size of the scored points of a revisit's later keyframe (m)")
    max_distance: float = Field(
        1.0, gt=0, description="a scored point with no submap point of the other keyframe within this is unmatched (m)"
    )
    max_normal_z: float = Field(
        0.7, gt=0, le=1, description="points whose normal's z component exceeds this (ground, roofs) are not scored"
    )
    max_revisit_residual: float = Field(
        0.4, gt=0, description="flag a keyframe whose revisit point-to-plane RMS exceeds this (m)"
    )
    max_loop_residual: float = Field(
        0.5,
        gt=0,
        description="flag a loop whose optimized relative pose is farther than this from its measured one (m)",
    )
    max_loop_residual_deg: float = Field(2.0, gt=0, description="... or turned more than this from it (deg)")
    stretch_gap: int = Field(5, ge=0, description="flagged keyframes at most this many keyframes apart: one stretch")


class ChangesConfig(Section):
    """Change detection between the sessions of a joined map (``slam.map_changes``): where a later session
    disagrees with an earlier one, the map cloud takes the later one's points."""

    enabled: bool = Field(True, description="detect changes when sessions join (extend, merge)")
    pair_radius: float = Field(
        4.0, gt=0, description="keyframes of different sessions this close in the optimized map are compared (m) ..."
    )
    pairs_per_keyframe: int = Field(2, ge=1, description="... each later keyframe with this many nearest earlier ones")
    max_range: float = Field(
        30.0, gt=0, description="points farther than this from the other keyframe are not tested (m)"
    )
    max_normal_z: float = Field(
        0.7, gt=0, le=1, description="points whose normal's z component exceeds this (ground, roofs) are not tested"
    )
    max_distance: float = Field(
        0.8, gt=0, description="a point with no point of the other keyframe within this disagrees with it (m) ..."
    )
    free_margin: float = Field(
        1.0,
        gt=0,
        description="... when every return of the other keyframe around its direction lies this far beyond it (m)",
    )
    angular_resolution_deg: float = Field(1.0, gt=0, description="cell size of the range images of that test (deg)")
    transient_keyframes: int = Field(
        5,
        ge=0,
        description="a later point its own session saw through from one of this many keyframes before or after is "
        "something moving, not a change (0: not checked)",
    )
    voxel: float = Field(1.0, gt=0, description="disagreeing points are grouped in voxels of this size (m) ...")
    min_points: int = Field(
        15, ge=1, description="... a region (connected voxels) holds this many of them, at least ..."
    )
    min_pairs: int = Field(2, ge=1, description="... found by this many keyframe pairs, at least")
    dilate: int = Field(
        1, ge=0, description="the map cloud drops earlier sessions' points within this many voxels of a changed one"
    )


class MapConfig(Section):
    map_voxel: float = Field(0.5, description="voxel size of the global map cloud (m)")
    fingerprint_method: str = Field(
        "locnet++rerank",
        description="locnet++rerank (LocNet++ re-ranked by Scan Context's column shift) | locnet++ | locnet++sc (with "
        "the Scan Context spectrum) | locnet (the paper's) | fast-histogram | scan-context | spin-image | esf",
    )
    weights: Path | None = Field(
        None, description="LocNet or LocNet++ weights file; None: the weights shipped with locnet"
    )


class RelocConfig(Section):
    particles: int = Field(2000, description="particles of the Monte Carlo localization")
    top_k: int = Field(1, description="nearest map fingerprints that form one mixture observation (1: the paper's)")
    index_backend: IndexBackend = Field("kdtree", description=INDEX_BACKEND_HELP)
    observation_sigma: float = Field(3.0, description="observation noise: particle distance to a matched keyframe (m)")
    motion_sigma_t: float = Field(
        0.1, description="odometry translation noise per frame: this share of the step, plus 0.05 m"
    )
    motion_sigma_yaw_deg: float = Field(1.0, description="odometry yaw noise per frame (deg)")
    initial_sigma: float = Field(3.0, description="global start: particle position spread around the keyframes (m)")
    outlier_likelihood: float = Field(
        0.01, description="likelihood floor of a particle, so that one wrong match cannot wipe out the truth"
    )
    resample_ess: float = Field(0.5, description="resample when the effective sample size drops below this share")
    injection_share: float = Field(
        0.25, description="an inconsistent observation redraws this share of particles around the matches, uniform yaw"
    )
    min_consistency: float = Field(
        0.02, description="observations whose mean particle likelihood is below this are inconsistent (kidnapping)"
    )
    max_fingerprint_distance: float | None = Field(
        None, description="farther matches are no observations; None: fingerprint_gate_factor x the map's own range"
    )
    fingerprint_gate_factor: float = Field(
        2.0, description="plausible match distance: this times the 95th percentile of the map's neighbour distances"
    )
    mode_radius: float = Field(
        8.0, description="the estimate: the particles within this of the heaviest cell of a grid of this size (m)"
    )
    converged_weight: float = Field(0.8, description="convergence needs the mode to hold this share of the weight")
    converged_spread: float = Field(
        2.0, description="converged when the mode's weighted position spread is below this (m)"
    )
    converged_yaw_spread_deg: float = Field(10.0, description="... and the circular yaw spread below this (deg)")
    min_frames: int = Field(5, description="frames before convergence may be declared")
    heading_search: bool = Field(
        True, description="once the position has converged, find the heading by a yaw search of the scan and ICP"
    )
    heading_spread: float = Field(
        8.0, description="the heading search starts once the weighted position spread is below this (m)"
    )
    heading_min_frames: int = Field(1, description="... for this many consecutive frames")
    heading_steps: int = Field(36, description="coarse yaws scored by the heading search")
    heading_hypotheses: int = Field(3, description="best coarse yaws refined by ICP; passing ones must agree")
    heading_samples: int = Field(2000, description="scan structure points scored per coarse yaw")
    heading_radius: float = Field(2.0, description="a scored point counts when a map point is within this (m)")
    heading_min_fitness: float = Field(
        0.45, description="share of the scan's structure points (walls, poles) the heading found must fit, at least"
    )
    heading_margin: float = Field(
        1.5, description="... and it must fit this many times the structure share of any other answer it found"
    )
    icp_voxel: float = Field(
        0.5, description="voxel size of the scan and of the local map target in ICP against the map (m)"
    )
    icp_max_correspondence: float = Field(1.0, description="correspondence radius of ICP against the map (m)")
    icp_max_rmse: float = Field(0.4, description="ICP inlier RMSE, at most (m)")
    local_map_radius: float = Field(60.0, description="without submaps: ICP uses the map cloud within this radius (m)")
    local_map_keyframes: int = Field(
        8, description="ICP target: the submaps of this many nearest keyframes (0: the voxelized global map cloud)"
    )
    track_voxel: float = Field(
        1.0, description="voxel size of the scan in tracking ICP (m; the target stays at icp_voxel)"
    )
    icp_relative_change: float = Field(
        1e-4,
        gt=0,
        description="an ICP pass against the map ends when fitness and RMSE change less than this (relative)",
    )
    track_min_fitness: float = Field(0.5, description="tracking ICP fitness below this counts as a failure")
    track_max_jump: float = Field(1.0, description="an ICP correction of odometry larger than this is a failure (m)")
    track_fine_correspondence: float | None = Field(
        0.3, description="a passing tracking ICP is refined with this correspondence radius (m; None: not refined)"
    )
    track_sharpen_iterations: int = Field(5, ge=1, description="... for at most this many ICP iterations")
    failures_to_lost: int = Field(3, description="consecutive tracking failures before falling back to global MCL")
    max_odometry_step: float = Field(
        5.0, description="an odometry step longer than this per frame is a jump in the log: odometry restarts (m)"
    )
    seed: int = Field(0, description="random seed of the particle filter")

    installed_backend = field_validator("index_backend")(_index_backend_installed)


class VizConfig(Section):
    rerun: str = Field("off", description="off | spawn | save:PATH.rrd | PATH.rrd | connect[:ADDR]")
    scan_every: int = Field(5, ge=1, description="a scan cloud every n frames, at most (trajectories: every frame)")
    max_scan_points: int = Field(20000, ge=1, description="scans are strided down to at most this many points")
    map_voxel: float = Field(1.0, gt=0, description="map clouds are voxel-downsampled to this size before logging (m)")
    max_map_points: int = Field(300000, ge=1, description="... then strided down to at most this many points")
    max_trajectory_vertices: int = Field(
        1000, ge=2, description="trajectory strips are strided down to this many vertices"
    )
    max_particles: int = Field(2000, ge=1, description="particles logged per frame (the heaviest ones)")
    heading_arrows: int = Field(100, ge=0, description="yaw arrows drawn for this many of the heaviest particles")


class EvalConfig(Section):
    distances: list[float] = Field([2.0, 3.0, 5.0, 10.0], description="p: a pair is a true match within p (m)")
    exclude_window_s: float = Field(30.0, description="pairs closer in time than this are not matched (s)")
    seed: int = Field(0, description="world seed of the simulated evaluation drives (training uses other seeds)")
    sequences: list[str] = Field(
        ["00", "02", "05", "06", "08"], description="KITTI trajectories evaluated (Tables I, II)"
    )
    frame_step: int = Field(5, description="evaluate every n-th scan of each trajectory")
    methods: list[str] = Field(
        ["locnet++", "locnet++sc", "locnet++rerank", "locnet", "fast-histogram", "scan-context", "spin-image", "esf"],
        description="fingerprint methods compared",
    )
    sensors: list[str] = Field(
        ["hdl64", "vlp16"],
        min_length=1,
        description="sensors of the within-drive columns of Table II, each on every sequence; Table I is the first's",
    )
    cross_session_sensor: str = Field(
        "vlp16", description="sensor of the cross-session setting (map: session 0, queries: session 1)"
    )
    localization_p: float = Field(
        3.0, description="a localization succeeds when the nearest map scan is within this (m)"
    )
    worlds: list[Literal["town", "heldout"]] = Field(
        ["town", "heldout"], description="world families evaluated: town (training family), heldout (never trained on)"
    )


class PipelineConfig(Section):
    data: DataConfig = DataConfig()
    sim: SimConfig = SimConfig()
    odometry: OdometryConfig = OdometryConfig()
    keyframes: KeyframeConfig = KeyframeConfig()
    representation: RepresentationConfig = RepresentationConfig()
    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()
    loops: LoopConfig = LoopConfig()
    verification: VerificationConfig = VerificationConfig()
    graph: GraphConfig = GraphConfig()
    start_repair: StartRepairConfig = StartRepairConfig()
    quality: QualityConfig = QualityConfig()
    changes: ChangesConfig = ChangesConfig()
    map: MapConfig = MapConfig()
    reloc: RelocConfig = RelocConfig()
    viz: VizConfig = VizConfig()
    eval: EvalConfig = EvalConfig()

    def finalize(self) -> PipelineConfig:
        """Fill derived defaults in one place."""
        if self.odometry.voxel_size is None:
            self.odometry.voxel_size = self.data.max_range / 100.0
        return self


def load_config(path: Path | None = None, overrides: dict | None = None) -> PipelineConfig:
    """Load YAML (missing sections keep defaults), apply dotted overrides like {"reloc.particles": 500}."""
    raw: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        raw = yaml.safe_load(path.read_text()) or {}
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: expected a mapping of sections, got {type(raw).__name__}")
    for dotted, value in (overrides or {}).items():
        node = raw
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return PipelineConfig.model_validate(raw).finalize()


def dump_config(config: PipelineConfig) -> str:
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


def save_config(config: PipelineConfig, folder: Path) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "config.yaml"
    out.write_text(dump_config(config))
    return out
