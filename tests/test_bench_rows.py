"""The bench summary tables: a mode that ran no case shows no rate."""

from __future__ import annotations

from pipeline.bench.execute import rows


def _mode(ok: int, n: int, cases: int) -> dict:
    return {"cases": cases, "successes": ok, "procedures": n, "success_rate": ok / n if n else 0.0,
            "collisions_detected": 0}


def test_execute_rows_show_no_rate_for_a_mode_not_run():
    result = {"scenarios": {"general": {"closed_loop": _mode(47, 48, 8), "open_loop": _mode(0, 0, 0)}},
              "closed_loop": _mode(47, 48, 8), "open_loop": _mode(0, 0, 0)}
    headers, table = rows(result)
    assert headers[3] == "closed %" and headers[5] == "open %"
    assert table[0][2:6] == ["47/48", "97.9%", "0/0", "-"]
    assert table[-1][:6] == ["all", 8, "47/48", "97.9%", "0/0", "-"]
