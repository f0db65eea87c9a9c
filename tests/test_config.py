import subprocess
import sys

import numpy as np
import pytest
import yaml

from slam.config import PipelineConfig, dump_config, load_config, save_config
from slam.datasets.base import FrameRange


def test_dump_and_load_round_trip(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(dump_config(PipelineConfig().finalize()))
    loaded = load_config(path)
    assert loaded == PipelineConfig().finalize()


def test_derived_voxel_size_filled_from_max_range():
    config = load_config(overrides={"data.max_range": 50.0})
    assert config.odometry.voxel_size == pytest.approx(0.5)
    explicit = load_config(overrides={"data.max_range": 50.0, "odometry.voxel_size": 0.8})
    assert explicit.odometry.voxel_size == pytest.approx(0.8)


def test_partial_yaml_keeps_other_defaults(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"reloc": {"particles": 123}}))
    config = load_config(path)
    assert config.reloc.particles == 123
    assert config.keyframes == PipelineConfig().keyframes


def test_unknown_key_is_rejected(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"reloc": {"particels": 5}}))
    with pytest.raises(ValueError, match="particels"):
        load_config(path)


def test_missing_and_non_mapping_config(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="mapping"):
        load_config(bad)


def test_save_config_writes_next_to_results(tmp_path):
    out = save_config(load_config(overrides={"reloc.particles": 7}), tmp_path / "run")
    assert yaml.safe_load(out.read_text())["reloc"]["particles"] == 7


@pytest.mark.parametrize(
    "text, length, expected",
    [("", 5, [0, 1, 2, 3, 4]), ("1:4", 5, [1, 2, 3]), ("::2", 5, [0, 2, 4]), ("3", 5, [0, 1, 2]), ("2:", 5, [2, 3, 4])],
)
def test_frame_range(text, length, expected):
    assert FrameRange.parse(text).indices(length).tolist() == expected


@pytest.mark.parametrize("text", ["a:b", "1:2:3:4", "::0", "::-1"])
def test_frame_range_rejects_bad_text(text):
    with pytest.raises(ValueError):
        FrameRange.parse(text)


def test_frame_range_outside_log():
    with pytest.raises(ValueError, match="only 5 frames"):
        FrameRange.parse("10:20").indices(5)


def test_cli_version_help_and_dump_config(tmp_path):
    exe = [sys.executable, "-m", "slam.cli"]
    out = subprocess.run([*exe, "--version"], capture_output=True, text=True, check=True).stdout
    assert out.startswith("locnet-slam ")
    help_text = subprocess.run([*exe, "--help"], capture_output=True, text=True, check=True).stdout
    assert "Examples" in help_text and "dump-config" in help_text
    target = tmp_path / "default.yaml"
    subprocess.run([*exe, "dump-config", "--out", str(target)], capture_output=True, text=True, check=True)
    assert load_config(target) == PipelineConfig().finalize()
    assert np.isclose(yaml.safe_load(target.read_text())["representation"]["d_max"], 0.41)
