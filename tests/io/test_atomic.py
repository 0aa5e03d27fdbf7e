"""Atomic outputs: a failed stage leaves nothing behind; existing folders are refused."""

import pytest

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir, atomic_write_json


def test_failed_stage_leaves_no_partial_output(tmp_path):
    out = tmp_path / "stage"
    with pytest.raises(RuntimeError):
        with atomic_dir(out) as tmp:
            (tmp / "half.json").write_text("{")
            raise RuntimeError("crash in the middle")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_success_appears_complete(tmp_path):
    out = tmp_path / "stage"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("done")
    assert (out / "a.txt").read_text() == "done"


def test_non_empty_output_is_refused_unless_forced(tmp_path):
    out = tmp_path / "stage"
    out.mkdir()
    (out / "old").write_text("keep")
    with pytest.raises(UserError, match="not empty"):
        with atomic_dir(out):
            pass
    assert (out / "old").read_text() == "keep"
    with atomic_dir(out, force=True) as tmp:
        (tmp / "new").write_text("x")
    assert (out / "new").exists() and not (out / "old").exists()


def test_atomic_write_json(tmp_path):
    atomic_write_json(tmp_path / "r.json", {"a": 1})
    assert (tmp_path / "r.json").read_text().strip().startswith("{")
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
