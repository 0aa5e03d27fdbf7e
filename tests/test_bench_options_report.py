"""Bench options (flag, then environment, then default), their --help, and `bench report`: the results page made
from bench JSON, the same bytes for the same JSON, a clear error for a bad file."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.bench import options
from pipeline.bench.dmp import notes, verdicts
from pipeline.bench.report import render, write_report
from pipeline.cli import build_parser
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _no_given():
    options.set_given("execute", {})
    yield
    options.set_given("execute", {})


def test_flag_beats_environment_beats_default(monkeypatch):
    monkeypatch.delenv("EXEC_BENCH_CASES", raising=False)
    assert options.value("execute", "cases") is None  # the per-scenario defaults of pipeline/bench/execute.py
    monkeypatch.setenv("EXEC_BENCH_CASES", "3")
    assert options.value("execute", "cases") == 3
    in_effect = options.set_given("execute", {"cases": 1, "workers": None})
    assert options.value("execute", "cases") == 1 and in_effect["cases"] == 1
    monkeypatch.setenv("EXEC_BENCH_CASES", "three")
    with pytest.raises(UserError, match="EXEC_BENCH_CASES"):
        options.set_given("execute", {})
    monkeypatch.delenv("EXEC_BENCH_CASES")


def test_execute_cases_follow_the_flag(monkeypatch):
    from pipeline.bench import execute

    monkeypatch.delenv("EXEC_BENCH_CASES", raising=False)
    monkeypatch.delenv("EXEC_BENCH_OPEN_CASES", raising=False)
    assert execute.cases()[0] == execute.CASES
    options.set_given("execute", {"cases": 2, "open_cases": 1})
    closed, open_ = execute.cases()
    assert set(closed.values()) == {2} and set(open_.values()) == {1} and set(closed) == set(execute.CASES)


def test_every_bench_option_is_a_documented_flag():
    ap = build_parser()
    bench = next(a for a in ap._subparsers._group_actions[0].choices.items() if a[0] == "bench")[1]
    per_bench = bench._subparsers._group_actions[0].choices
    for name, opts in options.OPTIONS.items():
        helps = {f for a in per_bench[name]._actions for f in a.option_strings}
        for opt in opts:
            assert opt.flag in helps, (name, opt.flag)
            assert opt.env in options.help_text(opt)
    args = ap.parse_args(["bench", "people", "--demos", "6", "--prepare-only", "--json", "x.json"])
    assert args.opt_demos == 6 and args.opt_prepare_only is True and args.opt_dev is None


def test_negative_count_is_a_user_error():
    r = subprocess.run([sys.executable, "cli.py", "bench", "execute", "--cases", "-1", "--json", "/tmp/x.json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "must not be negative" in r.stderr and "Traceback" not in r.stderr


def _dmp_result() -> dict:
    n = 18
    cfg = [{"angle_deg": 20.0 * k, "da_dmp_angle_rad": 0.0, "length_dmp": 0.45 if k != 8 else 0.43,
            "length_da_dmp": 0.437, "shape_error_dmp": 0.01 + 0.001 * k, "shape_error_da_dmp": 0.001}
           for k in range(n)]
    err = {"max_position_error_m": 0.0004, "max_angle_error_rad": 0.001}
    return {"bench": "dmp", "seed": 0, "date": "2026-12-21", "commit": "abc1234", "wall_s": 25.0, "options": {},
            "reference_match": {**err, "ours_vs_demo": err, "theirs_vs_demo": err, "ours_lstsq_vs_demo": err,
                                "learn_dmp_vs_demo": err, "theirs_default_vs_demo": err},
            "speed": {"ours_s": 0.03, "movement_primitives_s": 0.13, "ratio": 0.23},
            "rotation_study": {"configurations": cfg, "demo_length": 0.440, "da_dmp_not_longer_count": 17,
                               "da_dmp_shape_not_worse_count": 18, "da_dmp_length_within_tol_count": 18,
                               "length_tolerance": 0.01, "mean_length_dmp": 0.449, "mean_length_da_dmp": 0.437,
                               "mean_shape_error_dmp": 0.0185, "mean_shape_error_da_dmp": 0.001}}


def test_dmp_verdicts_and_the_note_follow_the_numbers():
    r = _dmp_result()
    assert [v[-1] for v in verdicts(r)] == ["yes", "yes", "yes"]
    r["reference_match"]["learn_dmp_vs_demo"] = {"max_position_error_m": 0.002, "max_angle_error_rad": 0.0}
    r["rotation_study"]["da_dmp_length_within_tol_count"] = 17
    assert [v[-1] for v in verdicts(r)] == ["no", "yes", "no"]
    (note,) = notes(r)
    assert "160°" in note  # the one configuration where the plain DMP is shorter
    for c in r["rotation_study"]["configurations"]:
        c["length_dmp"] = 0.45
    assert notes(r) == []


def test_report_is_the_same_bytes_for_the_same_json(tmp_path):
    src = tmp_path / "bench"
    src.mkdir()
    (src / "dmp.json").write_text(json.dumps(_dmp_result()))
    write_report(src, tmp_path / "results.md")
    first = (tmp_path / "results.md").read_bytes()
    write_report(src, tmp_path / "results.md")
    assert (tmp_path / "results.md").read_bytes() == first
    text = first.decode()
    assert "## dmp:" in text and "2026-12-21 at commit abc1234" in text and "python cli.py bench dmp --json" in text
    assert re.search(r"\| DA-DMP keeps the demo's length \(±1 %\) +\| 18 of 18 +\| 18 of 18 +\| yes", text)


def test_report_refuses_a_bad_file(tmp_path):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(UserError, match="not readable JSON"):
        render(tmp_path)
    (tmp_path / "x.json").write_text(json.dumps({"bench": "nonsense"}))
    with pytest.raises(UserError, match="no known bench"):
        render(tmp_path)
    with pytest.raises(UserError, match="not a folder"):
        render(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no .json"):
        render(tmp_path / "empty")



def test_committed_results_page_is_what_the_committed_json_gives(monkeypatch):
    """docs/results.md is generated: it must be what `bench report` makes from docs/bench/ as committed."""
    monkeypatch.chdir(ROOT)
    assert render(Path("docs/bench")) == Path("docs/results.md").read_text()
