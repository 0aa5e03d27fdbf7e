"""Synthetic, domain-randomised training data for the YOLOX detector (``python cli.py synth``).

    python cli.py synth --out runs/synth/train --images 4000 --seed 1 --workers 1
    python cli.py synth --out runs/synth/val --images 300 --seed 2

Modules, one job each:

    config.py    SynthConfig (every setting and probability, validated), --shard / --size parsers
    scene.py     one randomised scene from one rng: camera, table, parts (mounted / dropped / held),
                 robot, hand, distractors, light direction; physics on box/cylinder proxies
    annotate.py  tight boxes of the visible mask, visible fraction from "alone" renders, thresholds
    augment.py   background fill, light colour/intensity, contrast, gamma, hue, saturation, noise, blur
    coco.py      annotations.json (COCO), scene_gt.json / scene_camera.json (BOP-style), merge_shards
    generate.py  the driver: per-process PyBullet clients, workers, shards, progress, summary,
                 contact sheet, atomic output

Dataset folder (appears complete or not at all):

    annotations.json    COCO; categories 1..8 = baseplate, shaft1, shaft2, gear0, gear1, gear2, gear3, hand;
                        file_name relative to the folder ("images/000000.jpg"); image id = index + 1;
                        bbox [x, y, w, h] in pixels (pixel edges), area = visible mask pixels, iscrowd 0,
                        plus "visible_fraction" per annotation
    images/NNNNNN.jpg   640x480 RGB (JPEG quality 85-95)
    scene_gt.json       BOP-style part poses (cam_R_m2c, cam_t_m2c in mm) of the annotated parts
    scene_camera.json   BOP-style cam_K per image (fx jitters ±3 %)
    contact_sheet.png   the first 12 images with their boxes
    summary.json, synth_config.json

Annotation rule: kept if ≥ 20 visible pixels (at 640x480) and visible fraction ≥ 0.3, where the
fraction is visible pixels / pixels of the same object rendered alone (unoccluded, same camera).
The ``hand`` class is the skin-coloured hand (palm, fingers, folded fingers, fingertip marks),
not the sleeve of the forearm.
"""
