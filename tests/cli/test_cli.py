"""The CLI shell through Typer's CliRunner: options, errors, lazy imports."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from perp_cli import __version__
from perp_cli.cli import app
from perp_cli.names import POLICIES

runner = CliRunner()


def test_help_lists_every_stage():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in (
        "collect",
        "train-pcp",
        "train-dti",
        "train-perp",
        "eval",
        "report",
        "artifacts",
    ):
        assert command in result.output


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_help_imports_no_heavy_library():
    code = (
        "import sys, json\n"
        "from perp_cli.cli import app\n"
        "try:\n    app(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(json.dumps([m for m in ('torch', 'stable_baselines3', 'sb3_contrib', 'libsumo')"
        " if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["collect", "--set", "no_such_key=1"],
        ["--set", "no_such_key=1", "eval"],
        ["eval", "--quick", "--no-progress", "--set", "no_such_key=1"],
    ],
)
def test_unknown_set_key_exits_2_naming_it(argv, store_root):
    result = runner.invoke(app, argv)
    assert result.exit_code == 2
    assert "no_such_key" in result.output and "Traceback" not in result.output


def test_config_file_before_the_command(tmp_path, store_root):
    bad = tmp_path / "bad.toml"
    bad.write_text("[eval]\nrolouts = 3\n")
    result = runner.invoke(app, ["--config", str(bad), "eval"])
    assert result.exit_code == 2 and "eval.rolouts" in result.output and "bad.toml" in result.output


@pytest.mark.parametrize("value", ["0", "-3", "abc"])
def test_bad_delta_exits_2(value, store_root):
    result = runner.invoke(app, ["train-pcp", "--delta", value])
    assert result.exit_code == 2 and "--delta" in result.output


def test_unknown_policy_lists_the_valid_ones(store_root):
    result = runner.invoke(app, ["eval", "--policy", "nope"])
    assert result.exit_code == 2
    assert "nope" in result.output and ", ".join(POLICIES) in result.output


@pytest.mark.parametrize(
    ("command", "key"),
    [
        ("train-pcp", "pcp.iterations"),
        ("train-pcp", "pcp.trials"),
        ("collect", "collect.rollouts"),
        ("train-dti", "dti.deltas"),
        ("train-perp", "residual.iterations"),
        ("train-perp", "residual.reward"),
        ("eval", "eval.rollouts"),
        ("eval", "eval.jobs"),
    ],
)
def test_help_shows_the_configs_default_of_each_key(command, key):
    """The defaults in a command's help are read from the config, never typed twice."""
    from perp_cli.cli import config_default
    from perp_cli.config import PerpConfig

    section, name = key.split(".")
    value = getattr(getattr(PerpConfig(), section), name)
    shown = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
    assert config_default(key) == shown
    result = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert result.exit_code == 0
    assert f"[{key}: {shown}]" in result.output
    assert f"[{key}]" not in result.output


def test_the_top_level_help_reads_no_config():
    """Reading the defaults costs pydantic's import: only a command's own help pays it."""
    code = (
        "import sys\n"
        "from perp_cli.cli import app\n"
        "try:\n    app(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('perp_cli.config' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
