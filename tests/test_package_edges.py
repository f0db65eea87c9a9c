"""The edges between the packages: locnet is a library of arrays in, fingerprints out, and imports no slam."""

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import locnet
from locnet.inference import DEFAULT_PP_WEIGHTS, DEFAULT_WEIGHTS


def test_no_locnet_module_imports_slam():
    modules = sorted(m.name for m in pkgutil.walk_packages(locnet.__path__, "locnet."))
    assert {"locnet.inference", "locnet.train", "locnet.evaluate", "locnet.dataset", "locnet.baselines"} <= set(modules)
    script = (
        "import importlib, sys\n"
        f"for name in {['locnet', *modules]!r}:\n"
        "    importlib.import_module(name)\n"
        "    leaked = [m for m in sys.modules if m == 'slam' or m.startswith('slam.')]\n"
        "    assert not leaked, f'{name} imported {leaked}'\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_shipped_weights_are_declared_package_data():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    root = Path(__file__).resolve().parents[1]
    declared = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["locnet"]
    package = Path(locnet.__file__).parent
    assert all((package / name).is_file() for name in declared), declared
    assert Path(str(DEFAULT_WEIGHTS)) == package / "weights" / "locnet_weights.pt"
    assert Path(str(DEFAULT_PP_WEIGHTS)) == package / "weights" / "locnetpp_weights.pt"
    assert {"weights/locnet_weights.pt", "weights/locnetpp_weights.pt"} <= set(declared)


def test_cli_registers_every_command_module():
    import slam.commands
    from slam.cli import COMMANDS, app

    modules = {m.name for m in pkgutil.iter_modules(slam.commands.__path__)} - {"common"}
    assert {module.__name__.rsplit(".", 1)[1] for module in COMMANDS.values()} == modules
    assert [command.name for command in app.registered_commands] == list(COMMANDS)


def test_loaders_do_not_import_the_registry():
    import ast

    import slam.datasets
    from slam.datasets.registry import LOADERS

    folder = Path(slam.datasets.__file__).parent
    for spec in LOADERS.values():
        module = sys.modules[spec.open.__module__]
        tree = ast.parse(Path(module.__file__).read_text())
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        assert "slam.datasets.registry" not in imported, module.__name__
        assert Path(module.__file__).parent == folder


def _box_or_ascii(text: str) -> bool:
    return all(ord(c) < 128 or 0x2500 <= ord(c) <= 0x257F for c in text)  # rich draws its panels with box characters


def test_every_help_renders_plain_text():
    """rich reads ``:name:`` as an emoji code (``A:B:STEP`` showed ``A🅱STEP``) and ``[...]`` as markup."""
    from typer.testing import CliRunner

    from slam.cli import COMMANDS, app

    runner = CliRunner()
    for args in (["--help"], *([name, "--help"] for name in COMMANDS)):
        done = runner.invoke(app, args, env={"COLUMNS": "120"})
        assert done.exit_code == 0, (args, done.output)
        assert "Usage:" in done.output and "--help" in done.output, args
        assert _box_or_ascii(done.output), (args, sorted({c for c in done.output if not _box_or_ascii(c)}))
    frames = runner.invoke(app, ["map", "--help"], env={"COLUMNS": "200"}).output
    assert "START:STOP:STEP" in frames


def test_errors_print_their_message_verbatim(tmp_path):
    from typer.testing import CliRunner

    from slam.cli import app

    done = CliRunner().invoke(app, ["simulate", "--out", str(tmp_path / "log"), "--frames", "[b]:2:3:4"])
    assert done.exit_code == 2
    assert "--frames must look like START:STOP:STEP, got '[b]:2:3:4'" in " ".join(done.output.split())
