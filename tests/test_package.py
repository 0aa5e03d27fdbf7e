"""The installable package: pyproject.toml declares the `oneshot` console command, and it runs the CLI's main."""

import importlib
import subprocess
import sys
import tomllib
from pathlib import Path

import cli
import pipeline.cli

ROOT = Path(__file__).resolve().parent.parent
# what the console script does, for a checkout where the package is not installed
AS_MODULE = [sys.executable, "-c", "import sys, pipeline.cli; sys.exit(pipeline.cli.oneshot())"]


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_entry_point_is_declared_and_resolves_to_the_cli():
    target = _project()["project"]["scripts"]["oneshot"]
    module, _, attr = target.partition(":")
    fn = getattr(importlib.import_module(module), attr)
    assert callable(fn)
    assert fn is pipeline.cli.oneshot
    assert cli.main is pipeline.cli.main  # `python cli.py` and `oneshot` run one main


def test_runtime_pins_match_requirements():
    """pyproject's dependencies and extras are the pins of requirements.txt (one source of versions)."""
    reqs = set()
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            reqs.add(line)
    project = _project()["project"]
    declared = set(project["dependencies"])
    for extra in ("bench", "dev"):
        declared |= set(project["optional-dependencies"][extra])
    assert declared <= reqs, declared - reqs
    assert "torch==2.13.0" in project["dependencies"]


def test_oneshot_help_exits_0():
    exe = Path(sys.executable).parent / "oneshot"
    cmd = [str(exe)] if exe.exists() else AS_MODULE
    r = subprocess.run([*cmd, "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: oneshot") and "record" in r.stdout


def test_oneshot_user_error_is_one_line_exit_2(tmp_path):
    r = subprocess.run([*AS_MODULE, "replay", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert r.stderr.startswith("oneshot replay: error:") and len(r.stderr.strip().splitlines()) == 1
