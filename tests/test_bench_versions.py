"""The benches' cache keys: a cached representation or skill is reused only by the code that made it."""

from pipeline.bench.versions import code_version, imitation_version, perception_version, sim_version


def test_code_version_follows_the_content(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 2\n")
    v = code_version([a, b])
    assert code_version([b, a]) == v  # order of listing does not matter
    a.write_text("x = 2\n")
    assert code_version([a, b]) != v


def test_a_documentation_edit_keeps_the_version_and_a_code_edit_changes_it(tmp_path):
    a = tmp_path / "a.py"
    a.write_text('"""Module."""\n\n\ndef f(x):\n    """Twice x."""\n    return 2 * x  # double\n')
    v = code_version([a])
    a.write_text('"""Module, better said."""\n\n\ndef f(x):\n    """Two times x."""\n\n    return 2 * x\n')
    assert code_version([a]) == v
    a.write_text('"""Module."""\n\n\ndef f(x):\n    """Twice x."""\n    return 3 * x\n')
    assert code_version([a]) != v
    a.write_text('def f(x):\n    "not a docstring" if x else None\n    return 2 * x\n')
    assert code_version([a]) != v


def test_versions_are_short_hex_and_distinct():
    vs = [sim_version(), perception_version(), imitation_version()]
    assert all(len(v) == 10 and int(v, 16) >= 0 for v in vs) and len(set(vs)) == 3
