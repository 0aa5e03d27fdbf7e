"""The command line: real help for every command, one-line errors with exit 2."""

import subprocess
import sys
from pathlib import Path

import pytest

import cli

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = ["record", "replay", "learn", "execute", "calibrate", "synth", "synth-from-recordings", "train-detector",
            "demo", "bench"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], capture_output=True, text=True, cwd=ROOT)


def test_every_design_command_is_registered():
    assert set(COMMANDS) <= set(cli.COMMANDS)


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help_explains_every_option(cmd):
    parser = cli.build_parser()
    sub = parser._subparsers._group_actions[0].choices[cmd]
    for action in sub._actions:
        if action.dest != "help":
            assert action.help and len(action.help) > 10, (cmd, action.dest)
    r = run(cmd, "--help")
    assert r.returncode == 0 and "usage:" in r.stdout


def test_top_level_help_lists_commands():
    r = run("--help")
    assert r.returncode == 0
    for cmd in COMMANDS:
        assert cmd in r.stdout


def test_bad_argument_is_one_line_and_exit_2():
    r = run("execute", "skill", "--out", "x", "--cases", "many")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_user_errors_of_every_stage_are_one_line_without_traceback(tmp_path):
    cases = [
        ("train-detector", str(tmp_path), "--out", str(tmp_path / "w.pt")),  # a dataset folder without annotations
        ("train-detector", str(tmp_path), "--out", str(tmp_path / "w.pt"), "--zoom-scale", "2"),  # not LO,HI
        ("replay", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")),
        ("learn", str(tmp_path / "nowhere"), "--out", str(tmp_path / "s")),
        ("execute", str(tmp_path), "--out", str(tmp_path / "e")),  # no skill.json there
        ("execute", str(tmp_path), "--out", str(tmp_path / "e"), "--robot", "ur5:10.0.0.2"),  # not ur:HOST
        ("execute", str(tmp_path), "--out", str(tmp_path / "e"), "--robot", "ur:10.0.0.2"),  # no --camera-json
        ("calibrate", "--out", str(tmp_path / "c"), "--camera", "webcam"),
        ("calibrate", "--out", str(tmp_path / "c"), "--robot", "ur:10.0.0.2"),  # no --camera-json
        ("record", "--out", str(tmp_path / "d"), "--source", "kinect"),
        ("record", "--out", str(tmp_path / "d"), "--source", "realsense"),  # no --camera-json / --seconds
        ("record", "--out", str(tmp_path / "d"), "--person", "speedy"),  # the valid names are listed
        ("record", "--out", str(tmp_path / "d"), "--camera", "webcam"),
    ]
    for args in cases:
        r = run(*args)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, (args, r.stderr)
        if "--person" in args:
            assert "valid: default, brisk, no_pause, hurried, slow, hesitant, random" in r.stderr
        if "--camera" in args:
            assert "valid: default, close_steep, far_flat, kinect_720p" in r.stderr
    assert not (tmp_path / "d").exists()  # nothing written
