"""Developer diagnostic: learn + score cached `bench people` demos one by one, with each procedure beside its
ground truth (gt/ is read here only to print it; nothing of the pipeline reads it).

    .venv/bin/python scripts/people_score.py [NAME_PART ...]     # e.g. s39001 (a cache folder name's start)

Uses each demo's newest representation under runs/bench_cache/people/. Do not run it on a bench's fresh test
demos before that bench has scored them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.bench.people import CACHE, _learned  # noqa: E402
from pipeline.bench.segmentation import _gt  # noqa: E402
from pipeline.scoring_segmentation import score_segmentation  # noqa: E402


def main(keys: list[str]) -> None:
    for d in sorted(CACHE.iterdir()):
        reps = sorted(d.glob("repr_*/representation.npz"), key=lambda q: q.stat().st_mtime)
        if not reps or (keys and not any(d.name.startswith(k) for k in keys)):
            continue
        demo = d / "demo"
        gt = _gt(demo)
        n = json.loads((demo / "camera.json").read_text())["frames"]
        pred, err = _learned(demo, reps[-1])
        s = score_segmentation(gt, pred, n, chain=True)
        print(f"{d.name[:60]:60s} mIoU {s.miou:.3f} recall {s.recall:.3f} chain {s.chain_correct} {err or ''}")
        for g in gt:
            m = [p for p in pred if p.target == g.target]
            got = f"{m[0].target}->{m[0].reference} {m[0].i_start}-{m[0].i_end}" if m else "-"
            print(f"    gt {g.target}->{g.reference} {g.i_start}-{g.i_end}   pred {got}")


if __name__ == "__main__":
    main(sys.argv[1:])
