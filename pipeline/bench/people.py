"""Population benchmark (DESIGN.md ``people``): segmentation and chain over many persons and cameras.

    $ python cli.py bench people --json runs/bench/people.json
    $ python cli.py bench people --demos 6 --seed 9 --json runs/bench/people_small.json  # a small set
    $ python cli.py bench people --exec-cases 3 ...   # + execute skills of three persons, 3 layouts each
    $ python cli.py bench people --prepare-only ...   # record + replay only; a later run scores
(options: ``python cli.py bench people --help``; pipeline/bench/options.py)

Protocol:
* Test demos are drawn with ``--seed`` s as seeds 30000 + 1000 s + k (fresh: a block not used while developing).
  Demo k has style STYLES[k % 6] and camera CAMERAS[(k + k // 12) % 4]: any 12 consecutive demos give every style
  twice and every camera three times, 24 give every style on every camera; each style has as many general as
  clutter layouts; orders are drawn among the valid assembly orders.
* ``--dev`` further demos (k = 100, 101, ...; random persons, cycling cameras) tune each peer's one main
  parameter, as in ``bench segmentation``; ours runs with its defaults.
* ``--default-demos`` demos of the default person on the default camera (k = 200, ...) check that its figures hold;
  they are scored (row person=default) but are not part of the population's "all" row.
* Ours is the whole ``learn`` (segmentation, chain and goals, grasps, DMPs): a learn that fails counts as mIoU 0 and
  a wrong chain. Peers read the same representation pixel tracks as ours.
* Rows: all demos, each style, each camera. Optionally (``--exec-cases`` > 0) the skills of the first demo of three
  styles (brisk, no_pause, hesitant; on the default camera where there is one) are executed closed loop on
  ``--exec-cases`` general layouts each (seeds 7600 + 10 seed + k).
Recordings and representations are cached under runs/bench_cache/people/ (a rerun costs only the scoring).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from pipeline.bench.options import value as option
from pipeline.bench.segmentation import OURS, _gt, demo_name, prepare_all, prepared_demo, random_order
from pipeline.bench.versions import perception_version
from pipeline.errors import UserError
from pipeline.imitation.baselines import METHODS, DevDemo, baseline_input, segment, tune
from pipeline.product import ROOT
from pipeline.scoring_segmentation import LabelledInterval, miou, score_segmentation
from pipeline.sim.camera import CAMERAS

CACHE = ROOT / "runs" / "bench_cache" / "people"
FIRST_SEED = 30000
STYLES = ("brisk", "no_pause", "hurried", "slow", "hesitant", "random")
EXEC_STYLES = ("brisk", "no_pause", "hesitant")


def demo_plan(seed: int, k: int) -> dict:
    rng = np.random.default_rng([seed, k, 20])
    cams = list(CAMERAS)
    if k >= 200:  # the default person, as before the population: its figures must not drop
        style, cam, clutter = "default", "default", k % 2 == 1
    elif k >= 100:  # development demos for the peers' tuning
        style, cam, clutter = "random", cams[(k - 100) % len(cams)], k % 2 == 1
    else:
        style, cam, clutter = STYLES[k % len(STYLES)], cams[(k + k // 12) % len(cams)], k % 12 >= 6
    return {"seed": FIRST_SEED + 1000 * seed + k, "person": style, "camera": cam, "order": random_order(rng),
            "layout": "clutter" if clutter else "general"}


def _learned(demo: Path, rep_path: Path) -> tuple[list[LabelledInterval], str | None]:
    """Ours: the whole ``learn``; its procedures, or [] and the one-line error a user would see."""
    from pipeline.imitation.learn import learn

    with tempfile.TemporaryDirectory() as tmp:
        try:
            skill = learn(demo, Path(tmp) / "skill", repr_path=rep_path, progress=False)
        except UserError as e:
            return [], str(e)
    return [LabelledInterval(p["i_start"], p["i_end"], p["target"], p["reference"])
            for p in skill.segmentation["procedures"]], None


def _group_rows(per_demo: list[dict], key: str) -> list[dict]:
    out = []
    for value in dict.fromkeys(d[key] for d in per_demo):
        ds = [d for d in per_demo if d[key] == value]
        row = {"group": f"{key}={value}", "demos": len({d["seed"] for d in ds}), "methods": {}}
        for name in dict.fromkeys(d["method"] for d in ds):
            m = [d for d in ds if d["method"] == name]
            row["methods"][name] = {k: float(np.mean([d[k] for d in m])) for k in ("miou", "recall")}
            row["methods"][name]["min_miou"] = float(min(d["miou"] for d in m))
            if name == OURS:
                row["methods"][name]["chain_correct"] = float(np.mean([d["chain_correct"] for d in m]))
                row["methods"][name]["learn_failures"] = sum(d["learn_error"] is not None for d in m)
        out.append(row)
    return out


def run(seed: int = 0) -> dict:
    from tqdm import tqdm

    n_dev = option("people", "dev")
    plans = ([demo_plan(seed, 100 + k) for k in range(n_dev)]
             + [demo_plan(seed, k) for k in range(option("people", "demos"))]
             + [demo_plan(seed, 200 + k) for k in range(option("people", "default_demos"))])
    prepare_all(plans, CACHE, "people")
    # record + replay only (the long part), and score in a later run from the cache: the scoring then runs once,
    # with the code as it is at that time
    if option("people", "prepare_only"):
        return {"prepared": len(plans), "plans": plans, "rows": []}
    data = []
    for plan in plans:
        demo, rep = prepared_demo(plan, CACHE)
        fps = float(json.loads((demo / "camera.json").read_text())["fps"])
        data.append((plan, demo, rep, fps, _gt(demo)))
    dev, test = data[:n_dev], data[n_dev:]
    xs = [baseline_input(*rep.motion()[::2], fps) for _, _, rep, fps, _ in data]
    tuned = {m: tune(m, None, [DevDemo(xs[k], [(g.i_start, g.i_end) for g in d[4]]) for k, d in enumerate(dev)],
                     miou) for m in METHODS}
    per_demo = []
    for k, (plan, demo, rep, fps, gt) in enumerate(tqdm(test, desc="learn + score", unit="demo")):
        n = len(rep.t)
        base = {"seed": plan["seed"], "person": plan["person"], "camera": plan["camera"], "layout": plan["layout"]}
        pred, err = _learned(demo, _rep_path(plan))
        s = score_segmentation(gt, pred, n, chain=True)
        per_demo.append({**base, "method": OURS, "miou": s.miou, "recall": s.recall,
                         "chain_correct": float(s.chain_correct), "learn_error": err,
                         "demo_s": n / fps})
        for name in METHODS:
            s = score_segmentation([(g.i_start, g.i_end) for g in gt], segment(name, xs[n_dev + k],
                                                                              tuned[name].param), n)
            per_demo.append({**base, "method": name, "miou": s.miou, "recall": s.recall})
    rows = _group_rows([{**d, "all": "all"} for d in per_demo if d["person"] != "default"], "all")
    rows += _group_rows(per_demo, "person") + _group_rows(per_demo, "camera")
    result = {"demos": len(test), "dev_demos": len(dev), "rows": rows, "per_demo": per_demo,
              "test_plans": [d[0] for d in test], "dev_plans": [d[0] for d in dev],
              "tuned": {m: {METHODS[m].param: tuned[m].param} for m in METHODS},
              "perception_version": perception_version()}
    ours = [d for d in per_demo if d["method"] == OURS]
    result["learn_failures"] = [{"seed": d["seed"], "person": d["person"], "camera": d["camera"],
                                 "error": d["learn_error"]} for d in ours if d["learn_error"]]
    result["best_in_every_row"] = all(max(r["methods"], key=lambda m: r["methods"][m]["miou"]) == OURS
                                      for r in rows)
    if option("people", "exec_cases") > 0:
        result["execute"] = _execute(seed, test, option("people", "exec_cases"))
    return result


def _rep_path(plan: dict) -> Path:
    return CACHE / demo_name(plan) / f"repr_{perception_version()}" / "representation.npz"


def _exec_case(job: tuple) -> dict:
    """One general layout with one person's skill, in a worker process."""
    from pipeline.reproduction.batch import run_execute

    style, skill, out, case_seed = job
    rep = run_execute(Path(skill), Path(out), cases=1, seed=case_seed, scenario="general", force=True)
    (c,) = rep.cases
    return {"style": style, "seed": c.seed, "success": [p.success for p in c.procedures],
            "reasons": [f"{c.seed} {p.target}: {p.reason}" for p in c.procedures if not p.success]}


def _execute(seed: int, test: list, n_cases: int) -> dict:
    """Skills of three persons (their first demo on the default camera, else their first), each run closed loop on
    ``n_cases`` general layouts (seeds 7600 + 10 seed + k, never used while developing), --workers cases side by
    side."""
    from pipeline.imitation.learn import learn
    from pipeline.jobs import Engine

    out, jobs = {}, []
    for style in EXEC_STYLES:  # the style's first demo on the default camera, else its first demo
        picks = sorted((d for d in test if d[0]["person"] == style), key=lambda d: d[0]["camera"] != "default")
        if not picks:
            continue
        plan, demo = picks[0][0], picks[0][1]
        skill = CACHE / demo_name(plan) / "skill"
        try:
            if not (skill / "skill.json").is_file():
                learn(demo, skill, force=True, repr_path=_rep_path(plan), progress=False)
        except UserError as e:
            out[style] = {"demo_seed": plan["seed"], "learn_error": str(e), "cases": 0, "procedures": 0, "successes": 0}
            continue
        out[style] = {"demo_seed": plan["seed"]}
        case_seeds = [7600 + 10 * seed + k for k in range(n_cases)]
        jobs += [(style, str(skill), str(CACHE / demo_name(plan) / f"exec_{s}"), s) for s in case_seeds]
    engine = Engine(max(1, option("people", "workers")), option("people", "ray"))
    cases = list(engine.map(_exec_case, jobs, desc="execute cases", unit="case", torch_threads=1))
    for style, v in out.items():
        if "learn_error" in v:
            continue
        cs = [c for c in cases if c["style"] == style]
        succ = [ok for c in cs for ok in c["success"]]
        v.update(cases=len(cs), procedures=len(succ), successes=int(sum(succ)),
                 success_rate=float(np.mean(succ)) if succ else 0.0, reasons=[r for c in cs for r in c["reasons"]])
    tot = list(out.values())
    n = sum(v["procedures"] for v in tot)
    out["all"] = {"cases": sum(v["cases"] for v in tot), "procedures": n, "successes": sum(v["successes"] for v in tot),
                  "success_rate": sum(v["successes"] for v in tot) / n if n else 0.0}
    return out


def rows(result: dict) -> tuple[list[str], list[list]]:
    if "prepared" in result:
        return ["prepared demos"], [[result["prepared"]]]
    peers = list(METHODS)
    headers = ["rows", "demos", "ours mIoU", "min", "recall", "chain", "learn fail", *peers]
    out = []
    for r in result["rows"]:
        o = r["methods"][OURS]
        out.append([r["group"], r["demos"], f"{o['miou']:.3f}", f"{o['min_miou']:.3f}", f"{o['recall']:.3f}",
                    f"{o['chain_correct']:.2f}", o["learn_failures"],
                    *[f"{r['methods'][m]['miou']:.3f}" for m in peers]])
    if "execute" in result:
        for style, v in result["execute"].items():
            # ours only (the peers segment, they do not execute): procedures that succeeded, in ours' column
            out.append([f"execute {style} (layouts, procedures ok)", v.get("cases", ""),
                        f"{v['successes']}/{v['procedures']}", "", "", "", "", *[""] * len(peers)])
    return headers, out
