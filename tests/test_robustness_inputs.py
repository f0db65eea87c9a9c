"""Bad input at every CLI entry point: a non-zero exit with one line naming the file (and frame), never a
traceback; a corrupt frame in the middle of a log stops the run or, with data.on_bad_frame=skip, is skipped."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from locnet.checkpoint import load_checkpoint, save_checkpoint
from locnet.inference import DEFAULT_WEIGHTS
from slam.cli import app
from slam.map_io import load_prior_map

FRAMES = 10
BAD = 5  # the corrupt frame, in the middle of the log

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def log(simulated_log) -> Path:
    return simulated_log(f"0:{FRAMES}")


@pytest.fixture(scope="module")
def locnet_map(log, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("maps") / "map"
    result = invoke("map", log, "--out", out)
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("files")
    text = folder / "notes.txt"
    text.write_text("not a drive log\n")
    png = folder / "picture.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    png_map = folder / "png_map"
    png_map.mkdir()
    shutil.copy(png, png_map / "map.png")
    return {"text": text, "png": png, "png_map": png_map}


def invoke(*args):
    return CliRunner(env={"COLUMNS": "2000"}).invoke(app, [str(a) for a in args])


def assert_clean_failure(result, *names: str) -> str:
    """Exit != 0 through typer (no escaped exception), and one error line naming every given string."""
    assert result.exit_code != 0, result.output
    assert isinstance(result.exception, SystemExit), f"escaped {result.exception!r}\n{result.output}"
    assert "Traceback" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.output
    for name in names:
        assert name in errors[0], errors[0]
    return errors[0]


def corrupt_copy(log: Path, folder: Path, how: str) -> Path:
    out = folder / how
    shutil.copytree(log, out)
    seq = out / "sequences" / "00"
    scan = seq / "velodyne" / f"{BAD:06d}.bin"
    raw = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
    if how == "truncated":
        scan.write_bytes(scan.read_bytes()[:1001])
    elif how == "nan":
        raw[:, :3] = np.nan
        raw.tofile(scan)
    elif how == "inf":
        raw[:, :3] = np.inf
        raw.tofile(scan)
    elif how == "empty":
        scan.write_bytes(b"")
        (seq / "fields" / f"{BAD:06d}.npz").unlink()
    elif how == "origin":
        raw[:, :3] = 0.0
        raw.tofile(scan)
    elif how == "few":
        raw[:40].tofile(scan)
        (seq / "fields" / f"{BAD:06d}.npz").unlink()
    elif how == "fields":
        (seq / "fields" / f"{BAD:06d}.npz").write_bytes(b"garbage")
    return out


@pytest.mark.parametrize("args, names", [
    (("map", "{missing}", "--out", "{tmp}/m", "--method", "fast-histogram"), ["{missing}"]),
    (("map", "{text}", "--out", "{tmp}/m", "--method", "fast-histogram"), ["{text}"]),
    (("map", "{log}", "--out", "{tmp}/m", "--weights", "{png}"), ["{png}"]),
    (("relocalize", "{log}", "--map", "{missing}", "--out", "{tmp}/r"), ["{missing}"]),
    (("relocalize", "{log}", "--map", "{png}", "--out", "{tmp}/r"), ["{png}"]),
    (("relocalize", "{log}", "--map", "{png_map}", "--out", "{tmp}/r"), ["{png_map}"]),
    (("train", "--data", "{missing}", "--out", "{tmp}/w.pt"), ["{missing}"]),
    (("train", "--data", "{text}", "--out", "{tmp}/w.pt"), ["{text}"]),
    (("evaluate", "--out", "{tmp}/e", "--weights", "{png}"), ["{png}"]),
    (("evaluate", "--out", "{tmp}/e", "--weights", "{missing}"), ["{missing}"]),
    (("view", "{missing}", "--rerun", "save:{tmp}/v.rrd"), ["{missing}"]),
    (("view", "{png}", "--rerun", "save:{tmp}/v.rrd"), ["{png}"]),
    (("view", "{png_map}", "--rerun", "save:{tmp}/v.rrd"), ["{png_map}"]),
    (("info", "{missing}"), ["{missing}"]),
    (("info", "{png}"), ["{png}"]),
    (("fingerprint", "{missing}", "--out", "{tmp}/f.npy"), ["{missing}"]),
    (("fingerprint", "{text}", "--out", "{tmp}/f.npy"), ["{text}"]),
    (("fingerprint", "{log}", "--out", "{tmp}/f.npy", "--weights", "{png}"), ["{png}"]),
    (("simulate", "--route", "{missing}", "--out", "{tmp}/s"), ["{missing}"]),
    (("simulate", "--route", "{text}", "--out", "{tmp}/s"), ["{text}"]),
    (("simulate", "--route", "{png}", "--out", "{tmp}/s"), ["{png}"]),
    (("map", "{log}", "--out", "{tmp}/m", "--config", "{text}"), ["{text}"]),  # YAML, but not sections
    (("map", "{log}", "--out", "{tmp}/m", "--set", "data.min_points=[1"), ["--set"]),
    (("map", "{log}", "--out", "{tmp}/m", "--set", "reloc.particles=many"), ["reloc.particles"]),
])  # fmt: skip
def test_missing_and_wrong_files_are_one_line_errors(args, names, log, files, tmp_path):
    values = {"log": log, "tmp": tmp_path, "missing": tmp_path / "does_not_exist", **files}
    result = invoke(*(a.format(**values) for a in args))
    assert_clean_failure(result, *(n.format(**values) for n in names))
    assert not any(p.name.startswith(("m", "s")) and p.is_dir() for p in tmp_path.iterdir()), "a failed run left output"


@pytest.mark.parametrize("how, message", [
    ("truncated", "not a multiple of 16"),
    ("nan", "NaN or infinite"),
    ("inf", "NaN or infinite"),
    ("empty", "empty scan"),
    ("origin", "at the sensor origin"),
    ("few", "only 40 of 40 points"),
    ("fields", "not a fields file"),
])  # fmt: skip
def test_bad_frame_names_file_and_frame_in_every_reader(how, message, log, tmp_path):
    bad = corrupt_copy(log, tmp_path, how)
    scan = f"{BAD:06d}"
    for args in (("map", bad, "--out", tmp_path / "m", "--method", "fast-histogram"),
                 ("fingerprint", bad, "--out", tmp_path / "f.npy", "--method", "fast-histogram")):  # fmt: skip
        line = assert_clean_failure(invoke(*args), str(bad), scan)
        assert message in line
    assert not (tmp_path / "m").exists() and not (tmp_path / "f.npy").exists()
    info = invoke("info", bad)  # info samples frames and counts bad ones instead of failing
    assert info.exit_code == 0 and "bad frames" in info.output and message in info.output, info.output


def test_corrupt_frame_mid_log_stops_or_is_skipped(log, tmp_path):
    bad = corrupt_copy(log, tmp_path, "truncated")
    stopped = invoke("map", bad, "--out", tmp_path / "stopped", "--method", "fast-histogram")
    assert_clean_failure(stopped, f"{BAD:06d}.bin", "truncated")
    assert not (tmp_path / "stopped").exists()

    out = tmp_path / "skipped"
    skipped = invoke("map", bad, "--out", out, "--method", "fast-histogram", "--set", "data.on_bad_frame=skip")
    assert skipped.exit_code == 0, skipped.output
    assert f"{FRAMES} ({1} skipped)" in skipped.output
    assert any(line.startswith("warning:") and f"frame {BAD} skipped" in line and "000005.bin" in line
               for line in skipped.output.splitlines()), skipped.output  # fmt: skip
    prior = load_prior_map(out)
    assert prior.manifest["created"]["skipped_frames"] == [BAD]
    assert len(prior.frame_poses) == FRAMES  # one pose line per input frame, the skipped one included
    assert BAD not in prior.keyframe_frames


@pytest.mark.parametrize("how", ["duplicate", "decreasing"])
def test_duplicate_or_decreasing_stamps_name_the_line(how, log, tmp_path):
    bad = tmp_path / how
    shutil.copytree(log, bad)
    times = bad / "sequences" / "00" / "times.txt"
    stamps = np.loadtxt(times)
    stamps[6] = stamps[5] if how == "duplicate" else stamps[4]
    np.savetxt(times, stamps)
    for args in (("map", bad, "--out", tmp_path / "m", "--method", "fast-histogram"), ("info", bad)):
        line = assert_clean_failure(invoke(*args), f"{times}:7", how)
        assert "strictly increase" in line


def test_poses_file_of_the_wrong_length(log, tmp_path):
    bad = tmp_path / "short_poses"
    shutil.copytree(log, bad)
    poses = bad / "poses" / "00.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[: FRAMES - 3]))
    for args in (("map", bad, "--out", tmp_path / "m", "--method", "fast-histogram"), ("info", bad),
                 ("train", "--data", bad, "--out", tmp_path / "w.pt")):  # fmt: skip
        line = assert_clean_failure(invoke(*args), str(poses))
        assert f"{FRAMES - 3} poses for {FRAMES} scans" in line


def test_damaged_maps_are_refused_by_relocalize_and_view(log, locnet_map, tmp_path):
    def damaged(name: str, damage) -> Path:
        copy = tmp_path / name
        shutil.copytree(locnet_map, copy)
        damage(copy)
        return copy

    def flip_fingerprint(folder: Path):
        rows = np.load(folder / "fingerprints.npy")
        rows[0, 0] += 1.0
        np.save(folder / "fingerprints.npy", rows)

    def future_version(folder: Path):
        manifest = json.loads((folder / "manifest.json").read_text())
        manifest["format_version"] = 99
        (folder / "manifest.json").write_text(json.dumps(manifest))

    cases = [
        (damaged("checksum", flip_fingerprint), "fingerprints.npy", "checksum mismatch"),
        (damaged("version", future_version), "version", "version 99"),
        (damaged("truncated_manifest", lambda f: (f / "manifest.json").write_text("{\"format\": ")), "manifest.json", "corrupt"),
        (damaged("missing_file", lambda f: (f / "submaps" / "points.npy").unlink()), "points.npy", "missing"),
    ]  # fmt: skip
    for folder, name, message in cases:
        for args in (
            ("relocalize", log, "--map", folder, "--out", tmp_path / "r"),
            ("view", folder, "--rerun", f"save:{tmp_path / 'v.rrd'}"),
        ):
            line = assert_clean_failure(invoke(*args), str(folder), name)
            assert message in line
        assert not (tmp_path / "r").exists()


def test_map_built_with_other_weights_is_refused(log, locnet_map, tmp_path):
    other = tmp_path / "other_weights.pt"
    checkpoint = load_checkpoint(DEFAULT_WEIGHTS)
    checkpoint.state_dict = {k: v + 0.01 if v.is_floating_point() else v for k, v in checkpoint.state_dict.items()}
    save_checkpoint(other, checkpoint)
    result = invoke("relocalize", log, "--map", locnet_map, "--out", tmp_path / "r", "--set", f"map.weights={other}")
    assert_clean_failure(result, str(locnet_map), "weights")
    # the map's own weights are fine
    ok = invoke("relocalize", log, "--map", locnet_map, "--out", tmp_path / "ok", "--frames", "0:4")
    assert ok.exit_code == 0, ok.output


def test_relocalization_is_deterministic(log, locnet_map, tmp_path):
    """Same log, same map, same seed: the same status and poses, byte for byte (MCL and ICP included)."""
    outputs = []
    for run in ("first", "second"):
        result = invoke("relocalize", log, "--map", locnet_map, "--out", tmp_path / run, "--frames", "0:8")
        assert result.exit_code == 0, result.output
        outputs.append({name: (tmp_path / run / name).read_text() for name in ("status.csv", "poses_kitti.txt")})
    assert outputs[0] == outputs[1]
    assert len(outputs[0]["status.csv"].splitlines()) == 9


def test_bad_training_scan_stops_or_is_skipped_and_reported(log, tmp_path):
    bad = corrupt_copy(log, tmp_path, "truncated")
    cache = tmp_path / "cache"
    tiny = [*("--epochs", "1"), *(item for setting in ("train.batch_size=8", "train.threads=1", "train.validation_fraction=0.5",
            "train.positive_radius=1.5", "train.negative_radius=2.5", "eval.exclude_window_s=0.05") for item in ("--set", setting))]  # fmt: skip
    stopped = invoke("train", "--data", bad, "--out", tmp_path / "stopped.pt", "--cache", cache, *tiny)
    assert_clean_failure(stopped, f"{bad}", f"{BAD:06d}.bin", "not a multiple of 16")
    assert not (tmp_path / "stopped.pt").exists()

    for run in ("first", "cached"):  # the second run reuses the representation cache the first one wrote
        out = tmp_path / f"{run}.pt"
        skipped = invoke(
            "train", "--data", bad, "--out", out, "--cache", cache, "--set", "data.on_bad_frame=skip", *tiny
        )
        assert skipped.exit_code == 0, skipped.output
        assert f"{FRAMES - 1} scans" in skipped.output
        warnings = [line for line in skipped.output.splitlines() if line.startswith("warning:")]
        assert len(warnings) == 1 and f"frame {BAD} skipped" in warnings[0] and f"{BAD:06d}.bin" in warnings[0], (
            skipped.output
        )
        assert load_checkpoint(out).epoch == 1

    # a cache holding a skipped frame does not let an error-mode run through
    again = invoke("train", "--data", bad, "--out", tmp_path / "again.pt", "--cache", cache, *tiny)
    assert_clean_failure(again, f"{BAD:06d}.bin", "not a multiple of 16")
