"""The bench summary tables: a mode that ran no case shows no rate."""

from __future__ import annotations

import pytest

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


def test_detector_rows_name_the_backend_and_the_plate_zoom():
    from pipeline.bench.detector import rows as det_rows

    per_class = {"baseplate": {"ap50": 1.0, "ap50_95": 0.9}, "shaft1": None}
    r = {"per_class": per_class, "map50": 0.9, "map50_95": 0.8, "hand": "n/a", "model": "nano",
         "input_size": [640, 480], "fps_threads": 2, "load_average_1min": 0.5, "fps_cpu": 40.0, "fps_cpu_1thread": 30.0,
         "fps_cpu_omp_passive": 39.0, "fps_cpu_torch": 25.0, "backend": "onnxruntime", "plate_zoom": 2.0, "images": 3}
    _, out = det_rows(r)
    labels = [row[0] for row in out]
    assert out[1][1:] == ["-", "-"]  # a class without a score shows none
    assert any("onnxruntime + plate zoom 2x" in s for s in labels)
    assert ["fps_cpu (PyTorch backend, 2 threads)", 25.0, ""] in out
    old = {k: v for k, v in r.items() if k not in ("backend", "plate_zoom", "fps_cpu_torch")}  # an older JSON
    _, out = det_rows(old)
    assert any("640x480, torch, 2 threads" in row[0] for row in out)
    assert not any("PyTorch backend" in row[0] for row in out)


def test_people_plans_cover_every_style_on_every_camera_with_both_layouts():
    from collections import Counter

    from pipeline.bench.people import STYLES, demo_plan
    from pipeline.sim.camera import CAMERAS

    plans = [demo_plan(0, k) for k in range(24)]
    assert Counter((p["person"], p["camera"]) for p in plans) == Counter({(s, c): 1 for s in STYLES for c in CAMERAS})
    for s in STYLES:
        assert Counter(p["layout"] for p in plans if p["person"] == s) == {"general": 2, "clutter": 2}
    first12 = Counter(p["camera"] for p in plans[:12])
    assert set(first12.values()) == {3}
    dev, default = [demo_plan(0, 100 + k) for k in range(3)], [demo_plan(0, 200 + k) for k in range(4)]
    seeds = [p["seed"] for p in plans + dev + default]
    assert len(set(seeds)) == len(seeds) and {p["seed"] for p in plans}.isdisjoint(demo_plan(1, k)["seed"]
                                                                                    for k in range(24))
    assert all(p["person"] == p["camera"] == "default" for p in default)


def test_people_rows_count_a_learn_failure_as_zero_and_ours_per_group():
    from pipeline.bench.people import _group_rows

    per_demo = [{"seed": 1, "person": "brisk", "camera": "default", "method": "kinetic_energy", "miou": 0.0,
                 "recall": 0.0, "chain_correct": 0.0, "learn_error": "procedure 3 ..."},
                {"seed": 2, "person": "brisk", "camera": "far_flat", "method": "kinetic_energy", "miou": 0.9,
                 "recall": 1.0, "chain_correct": 5 / 6, "learn_error": None},  # one procedure of six missed
                {"seed": 1, "person": "brisk", "camera": "default", "method": "pelt", "miou": 0.5, "recall": 0.5},
                {"seed": 2, "person": "brisk", "camera": "far_flat", "method": "pelt", "miou": 0.6, "recall": 0.6}]
    (row,) = _group_rows(per_demo, "person")
    assert row["group"] == "person=brisk" and row["demos"] == 2
    o = row["methods"]["kinetic_energy"]
    assert o["miou"] == 0.45 and o["min_miou"] == 0.0 and o["learn_failures"] == 1
    assert o["chain_correct"] == pytest.approx(5 / 12)  # the fraction of procedures right, not of demos
    assert [r["group"] for r in _group_rows(per_demo, "camera")] == ["camera=default", "camera=far_flat"]
