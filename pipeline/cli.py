"""One-shot assembly from a single RGB-D demonstration — command line.

    python cli.py demo                       # record → learn → execute on built-in defaults
    python cli.py record --out runs/d0/demo --seed 0
    python cli.py bench dmp --json runs/bench_dmp.json
    oneshot record --out runs/d0/demo        # the same, once installed (`pip install -e .`)

Thin by design: parse arguments, call one stage, turn user errors into one line + exit 2.

    demonstration ──► representation ──► imitation ──► reproduction
    (record)          (replay)            (learn)        (execute)
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

# Before torch is imported: OpenMP threads that spin while waiting make a 2-thread detector 6x slower on a
# loaded 2-core machine (2.9 vs 16.7 frames/s measured); passive waiting costs nothing when idle.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from pipeline.bench.options import OPTIONS, help_text
from pipeline.errors import NotImplementedYet, UserError
from pipeline.jobs import add_engine_options

PARTS_HELP = "baseplate, shaft1, shaft2, gear0, gear1, gear2, gear3"
# the names pipeline/sim/people.py and pipeline/sim/camera.py define (tests/sim/test_people.py keeps them equal)
PERSONS_HELP = ("default", "brisk", "no_pause", "hurried", "slow", "hesitant")
CAMERAS_HELP = ("default", "close_steep", "far_flat", "kinect_720p")
BENCH_HELP = {
    "segmentation": "kinetic-energy segmentation vs seven peer segmenters on recorded, replayed demos",
    "dmp": "our Cartesian DMP vs movement_primitives, and DA-DMP vs DMP in the paper's rotation study",
    "detector": "YOLOX mAP (pycocotools) on frames of recorded demos, and its CPU frame rate",
    "tracker": "the CAD tracker vs Open3D ICP from the same start on recorded demos",
    "execute": "closed- vs open-loop execution of a learned skill on new layouts of three scenarios",
    "pipeline": "record → learn → execute timed stage by stage",
    "safety": "the force watch: obstacles in each phase of execution, stops and peaks",
    "people": "learn over a population of persons and cameras: segmentation, chain, execution",
    "speed": "each stage of the main job timed against the time it is about, with a profile of each",
    "calibrate": "hand-eye calibration on every camera preset, scored against the simulator's true camera pose",
}
BENCHES = tuple(BENCH_HELP)


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line on stderr and exit 2 (no usage dump)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        sys.exit(2)


def _seed(p: argparse.ArgumentParser, default: int = 0) -> None:
    p.add_argument("--seed", type=int, default=default,
                   help=f"random seed; the same seed gives the same result (default: {default})")


def _ideal_cell(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--ideal-cell", action="store_true",
                   help=f"simulate a perfect cell (the true camera pose in camera.json, the rendered image as it is "
                        f"and, with a robot, the exact wrist force); by default {what}, and the camera loses depth on "
                        f"dark surfaces, its exposure drifts and its colours are noisy (pipeline/sim/realism.py)")


def _force(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true", help="replace the output folder if it exists and is not empty")


def _rerun(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd",
                   help=f"also write a rerun recording {what}; open it with `rerun FILE.rrd` (an existing file is "
                        f"replaced only with --force; docs/viewer.md)")


def build_parser(prog: str = "cli.py") -> argparse.ArgumentParser:
    run_as = "python cli.py" if prog == "cli.py" else prog
    ap = _Parser(prog=prog, description=__doc__.split("\n\n")[0].strip(),
                 formatter_class=argparse.RawDescriptionHelpFormatter,
                 epilog=f"Run `{run_as} COMMAND --help` for the options of a command.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("record", help="simulate one human demonstration and record it (RGB-D at 30 Hz)",
                       description="Simulate a human hand assembling the product once in the PyBullet cell and "
                                   "record it: camera.json, colour + 16-bit depth frames, and gt/ (scoring only).")
    p.add_argument("--out", type=Path, required=True, help="output folder for the recording (e.g. runs/d0/demo)")
    _seed(p)
    p.add_argument("--order", default=None,
                   help="comma-separated moved parts in assembly order (default: the paper's "
                        "gear0,shaft1,gear1,shaft2,gear2,gear3); parts: " + PARTS_HELP)
    p.add_argument("--layout", choices=("general", "clutter"), default="general",
                   help="initial part layout: random non-overlapping (general) or among distractors and "
                        "occluders (clutter) (default: general)")
    p.add_argument("--person", default="default", metavar="NAME",
                   help="who demonstrates: " + ", ".join(PERSONS_HELP) + ", or random (drawn from --seed within the "
                        "population's ranges, pipeline/sim/people.py) (default: default)")
    p.add_argument("--camera", default="default", metavar="NAME",
                   help="camera preset: " + ", ".join(CAMERAS_HELP) + " (default: default)")
    p.add_argument("--source", default="sim", metavar="sim|realsense[:SERIAL]",
                   help="sim: simulate the demonstration (default); realsense: capture a real person from a "
                        "RealSense camera (pyrealsense2, `pip install '.[real]'`), no gt/; needs --camera-json and "
                        "--seconds (--seed, --order, --layout, --person and --camera do not apply)")
    p.add_argument("--camera-json", type=Path, default=None, metavar="FILE",
                   help="with --source realsense: the calibrated camera.json (T_base_cam, width, height, fps)")
    p.add_argument("--seconds", type=float, default=None,
                   help="with --source realsense: how long to record (Ctrl-C stops early and keeps the frames)")
    _ideal_cell(p, "camera.json is off by a calibration error (up to 5 mm and 1 degree about the work area; the true "
                   "pose is in gt/camera_true.json, for scoring only)")
    _force(p)

    p = sub.add_parser("replay", help="object-centric representation of a recorded RGB-D video + overlay video",
                       description="Run detector + 6-DoF tracker over a recording (ours or TUM RGB-D with camera.json) "
                                   "and write repr/representation.npz and an overlay video.")
    p.add_argument("demo_dir", type=Path, nargs="+",
                   help="recording folder (ours, or a TUM RGB-D folder with camera.json); several: each is replayed "
                        "into OUT/<its folder name>/, side by side (--workers, --ray)")
    p.add_argument("--out", type=Path, required=True, help="output folder (representation.npz + overlay video)")
    add_engine_options(p)
    _rerun(p, "(one recording only) of the demo once the replay is done: the RGB-D frames with the camera pinhole, "
              "each part's tracked pose with its CAD mesh, the fingertips, the kinetic energy per part, and the "
              "procedures of a skill.json found beside the representation")
    _force(p)

    p = sub.add_parser("learn", help="segment the demo, build the procedure chain and the DMPs → skill.json",
                       description="Representation (if absent) → kinetic-energy segmentation → procedure chain with "
                                   "goal and grasp poses → Cartesian DMP / DA-DMP per procedure → skill.json + plots.")
    p.add_argument("demo_dir", type=Path, help="recording folder")
    p.add_argument("--out", type=Path, required=True, help="skill folder to write (skill.json + plots/)")
    p.add_argument("--repr", type=Path, default=None,
                   help="representation.npz to learn from (default: DEMO_DIR/../repr/representation.npz, made by "
                        "`replay` when absent)")
    _force(p)

    p = sub.add_parser("execute", help="run a learned skill on new random layouts with the simulated UR5",
                       description="Closed-loop execution (Algorithm 2 of the paper) of skill.json on N new layouts.")
    p.add_argument("skill_dir", type=Path, help="folder holding skill.json")
    p.add_argument("--out", type=Path, required=True, help="output folder (execute.json, summary.md)")
    p.add_argument("--cases", type=int, default=3, help="number of new random layouts (default: 3)")
    _seed(p)
    p.add_argument("--scenario", choices=("general", "clutter", "interference"), default="general",
                   help="layout scenario (default: general)")
    p.add_argument("--open-loop", action="store_true",
                   help="the paper's ablation: no re-observation of the part after grasping")
    _ideal_cell(p, "each case's camera.json is off by a calibration error (up to 5 mm and 1 degree about the work "
                   "area) and the wrist F/T sensor is noisy, drifts and feels the tool's weight and inertia")
    p.add_argument("--robot", default="sim", metavar="sim|ur:HOST[:HZ]",
                   help="sim: the simulated cell on --cases seeded layouts (default); ur:HOST: a real UR5 over "
                        "ur_rtde (RTDE at 125 Hz, or HZ: 500 on an e-Series), its Robotiq 2F-140 on port 63352 "
                        "and a RealSense camera, once on the layout in front of it (needs `pip install ur_rtde "
                        "pyrealsense2` and --camera-json; --cases, --seed and --scenario do not apply)")
    p.add_argument("--camera-json", type=Path, default=None, metavar="FILE",
                   help="with --robot ur:HOST: this cell's camera.json from a hand-eye calibration (T_base_cam)")
    _rerun(p, "of the execution once it is done: per case the outcome, phases and force-watch stops as "
              "events, the peak |Δf| per procedure against the threshold, the force plots, and (from traces/, where "
              "execute wrote them) the TCP path, the planned DA-DMP path and the |Δf| signal")
    _force(p)

    p = sub.add_parser("calibrate", help="hand-eye calibration of the static camera (where it is in the robot base)",
                       description="The robot shows a marker board on its gripper to the camera in --poses poses; "
                                   "OpenCV's calibrateHandEye gives T_base_cam. Writes OUT/camera.json and "
                                   "OUT/calibration.json (residual; in simulation also the error against the truth).")
    p.add_argument("--out", type=Path, required=True, help="output folder (camera.json, calibration.json)")
    _seed(p)
    p.add_argument("--camera", default="default", metavar="NAME",
                   help="simulated camera preset: " + ", ".join(CAMERAS_HELP) + " (default: default)")
    p.add_argument("--poses", type=int, default=None, help="board views (default: 24; at least 3)")
    p.add_argument("--robot", default="sim", metavar="sim|ur:HOST[:HZ]",
                   help="sim: the simulated cell (default); ur:HOST: a real UR5 with the board on its gripper "
                        "(needs --camera-json)")
    p.add_argument("--camera-json", type=Path, default=None, metavar="FILE",
                   help="with --robot ur:HOST: the camera's intrinsics and a rough T_base_cam to start from")
    _force(p)

    p = sub.add_parser("synth", help="domain-randomised synthetic detector dataset (COCO json + images)")
    p.add_argument("--out", type=Path, required=True, help="dataset folder")
    p.add_argument("--images", type=int, required=True, help="number of images")
    _seed(p)
    add_engine_options(p, default_workers=2)
    p.add_argument("--shard", default=None, help="i/n: write only shard i of n (to split one dataset over machines)")
    p.add_argument("--size", default="640x480", help="image size WxH; fx scales with W (default: 640x480)")
    p.add_argument("--p-assembled", type=float, default=None,
                   help="probability that an image shows some parts already mounted (default: 0.45)")
    p.add_argument("--p-held", type=float, default=None,
                   help="probability that the hand (or the robot) in an image holds a part (default: 0.35 hand, "
                        "0.4 robot); a higher value gives more parts in hand")
    _force(p)

    p = sub.add_parser("synth-from-recordings", help="detector dataset (COCO) from frames of recorded demos")
    p.add_argument("recordings", type=Path, nargs="+", help="recording folders written by `record` (with gt/)")
    p.add_argument("--out", type=Path, required=True, help="dataset folder")
    p.add_argument("--stride", type=int, default=5, help="every N-th frame (default: 5)")
    _force(p)

    p = sub.add_parser("train-detector", help="train YOLOX on a synthetic dataset")
    p.add_argument("dataset", type=Path, nargs="+", help="dataset folder(s) written by `synth` (several are "
                                                          "concatenated)")
    p.add_argument("--out", type=Path, required=True, help="weights file to write")
    p.add_argument("--model", choices=("nano", "tiny"), default="nano", help="model size (default: nano)")
    p.add_argument("--epochs", type=int, default=30, help="training epochs (default: 30)")
    p.add_argument("--val", type=Path, default=None, help="COCO val folder (written by `synth`): mAP every epoch")
    p.add_argument("--input-size", default="640x480",
                   help="letterbox size WxH, multiples of 32, the same at inference (default: 640x480)")
    p.add_argument("--crop", default="320x320", help="training crop size WxH of the letterboxed image (default: "
                                                     "320x320)")
    p.add_argument("--batch", type=int, default=16, help="images per iteration (default: 16)")
    p.add_argument("--optimizer", choices=("adamw", "sgd"), default="adamw",
                   help="adamw (default: fast from scratch on a CPU budget) or sgd (the YOLOX paper's)")
    p.add_argument("--lr", type=float, default=None, help="base learning rate (default: 4e-3 adamw, 0.01*batch/64 sgd)")
    p.add_argument("--no-aug-epochs", type=int, default=None,
                   help="final epochs without Mosaic/MixUp, with the L1 loss (default: 15%% of the epochs)")
    p.add_argument("--val-images", type=int, default=200, help="at most this many val images per epoch (default: 200)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1; the machine is shared)")
    p.add_argument("--resume", action="store_true", help="continue from WEIGHTS.ckpt (written after every epoch)")
    p.add_argument("--init", type=Path, default=None,
                   help="fine-tune: start from these weights with a fresh optimiser and schedule")
    p.add_argument("--zoom-prob", type=float, default=0.0,
                   help="fraction of training crops that are zoomed windows around one box, for the detector's "
                        "second, zoomed pass over the baseplate (default: 0)")
    p.add_argument("--zoom-scale", default="1.6,2.4", help="zoom factor range LO,HI of those crops (default: 1.6,2.4)")
    _seed(p)

    p = sub.add_parser("demo", help="the main job: record → learn → execute on built-in defaults, one summary")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (default: runs/demo)")

    p = sub.add_parser("bench", help="run a benchmark: prints a table, writes JSON",
                       description="Benchmarks: " + ", ".join(BENCHES) + f"; and `report`. Run `{run_as} bench NAME "
                                   "--help` for a benchmark's options.")
    benches = p.add_subparsers(dest="name", metavar="NAME", required=True, parser_class=_Parser,
                               help="the benchmark to run, or report")
    for name in BENCHES:
        b = benches.add_parser(name, help=BENCH_HELP[name], description=BENCH_HELP[name])
        b.add_argument("--json", type=Path, required=True, dest="json_out", help="where to write the JSON result")
        _seed(b)
        for opt in OPTIONS.get(name, ()):
            if opt.type is bool:
                b.add_argument(opt.flag, dest=f"opt_{opt.name}", action="store_const", const=True, default=None,
                               help=help_text(opt))
            else:
                b.add_argument(opt.flag, dest=f"opt_{opt.name}", type=opt.type, default=None, choices=opt.choices,
                               metavar=opt.name.upper(), help=help_text(opt))
    b = benches.add_parser("report", help="write docs/results.md from the committed bench JSON in docs/bench/",
                           description="Regenerate the results page from committed bench results: one section per "
                                       "JSON file, its table as the bench printed it, with the date, commit, seed and "
                                       "options of its run. The same JSON gives the same page, byte for byte.")
    b.add_argument("--from", dest="bench_dir", type=Path, default=Path("docs/bench"),
                   help="folder of bench JSON files (default: docs/bench)")
    b.add_argument("--out", type=Path, default=Path("docs/results.md"), help="page to write (default: docs/results.md)")
    return ap


# ---------------------------------------------------------------------------- commands
def _not_yet(what: str, issue: str) -> Callable[[argparse.Namespace], int]:
    def run(_args: argparse.Namespace) -> int:
        raise NotImplementedYet(f"{what} is not implemented yet ({issue})")
    return run


def _rerun_log(args: argparse.Namespace):
    """pipeline.viz.rerun_log when ``--rerun`` is given, its file name checked before the stage runs; else None."""
    if args.rerun is None:
        return None
    try:
        from pipeline.viz import rerun_log
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] != "rerun":
            raise
        raise UserError("--rerun needs the rerun-sdk package (pinned in requirements.txt; run `make setup`)") from None
    rerun_log.check_rrd_path(args.rerun, force=args.force)
    return rerun_log


def cmd_replay(args: argparse.Namespace) -> int:
    if len(args.demo_dir) > 1:
        if args.rerun is not None:
            raise UserError("--rerun logs one replay: give one recording")
        from pipeline.jobs import Engine
        from pipeline.representation.replay import print_many, replay_many

        print_many(replay_many(args.demo_dir, args.out, Engine.from_args(args), force=args.force))
        return 0
    viewer = _rerun_log(args)
    from pipeline.representation.replay import print_summary, replay

    (demo,) = args.demo_dir
    print_summary(replay(demo, args.out, force=args.force))
    if viewer is not None:
        viewer.log_replay(demo, args.out / "representation.npz", args.rerun)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    if args.source != "sim":
        kind, _, serial = args.source.partition(":")
        if kind != "realsense":
            raise UserError(f"--source {args.source!r}: expected sim or realsense[:SERIAL]")
        if args.camera_json is None or args.seconds is None:
            raise UserError("--source realsense needs --camera-json FILE and --seconds S")
        from pipeline.io.capture import capture_realsense

        r = capture_realsense(args.out, args.camera_json, args.seconds, serial=serial or None, force=args.force)
        print(f"{r['frames']} frames ({r['duration_s']:.1f} s, {r['fps_measured']:.1f} frames/s, {r['dropped']} "
              f"gaps over 1.5 frame periods) → {r['out']}")
        return 0
    # names checked before the simulator is imported (its import prints a banner on stderr)
    checks = (("person", args.person, (*PERSONS_HELP, "random")), ("camera", args.camera, CAMERAS_HELP))
    for flag, name, valid in checks:
        if name not in valid:
            raise UserError(f"unknown {flag} {name!r}; valid: {', '.join(valid)}")
    from pipeline.sim.record import RecordConfig, parse_order, print_summary, record

    cfg = RecordConfig(seed=args.seed, order=parse_order(args.order), layout=args.layout, person=args.person,
                       camera=args.camera, **({"calibration": None, "image": None} if args.ideal_cell else {}))
    print_summary(record(args.out, cfg, force=args.force))
    return 0


def _range(text: str, flag: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{flag}: expected LO,HI (two numbers), got {text!r}") from None
    if not 0 < lo <= hi:
        raise UserError(f"{flag}: expected 0 < LO <= HI, got {text!r}")
    return lo, hi


def cmd_train_detector(args: argparse.Namespace) -> int:
    from pipeline.representation.detector.train import TrainConfig, parse_wxh, train

    train(TrainConfig(dataset=args.dataset, out=args.out, model=args.model, epochs=args.epochs, val=args.val,
                      input_hw=parse_wxh(args.input_size, "--input-size"), crop_hw=parse_wxh(args.crop, "--crop"),
                      batch=args.batch, optimizer=args.optimizer, lr=args.lr, no_aug_epochs=args.no_aug_epochs,
                      val_images=args.val_images, threads=args.threads, resume=args.resume, init=args.init,
                      seed=args.seed, zoom_prob=args.zoom_prob, zoom_scale=_range(args.zoom_scale, "--zoom-scale")))
    return 0


def cmd_learn(args: argparse.Namespace) -> int:
    from pipeline.imitation.learn import learn

    learn(args.demo_dir, args.out, force=args.force, repr_path=args.repr)
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from synth.config import SynthConfig, parse_shard, parse_size
    from synth.generate import generate, print_summary

    width, height = parse_size(args.size)
    emphasis = {}
    if args.p_assembled is not None:
        emphasis["p_assembled"] = args.p_assembled
    if args.p_held is not None:
        emphasis.update(p_hand_holds=args.p_held, p_robot_holds=args.p_held)
    cfg = SynthConfig(images=args.images, seed=args.seed, width=width, height=height, workers=args.workers,
                      shard=parse_shard(args.shard), **emphasis)
    print_summary(generate(args.out, cfg, force=args.force, ray=args.ray))
    return 0


def cmd_synth_from_recordings(args: argparse.Namespace) -> int:
    from synth.from_recordings import export, print_summary

    print_summary(export(args.recordings, args.out, stride=args.stride, force=args.force))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.name == "report":
        from pipeline.bench.report import write_report

        write_report(args.bench_dir, args.out)
        return 0
    from pipeline.bench import run_bench

    given = {opt.name: getattr(args, f"opt_{opt.name}") for opt in OPTIONS.get(args.name, ())}
    return run_bench(args.name, args.json_out, seed=args.seed, options=given)


def cmd_demo(args: argparse.Namespace) -> int:
    from pipeline.demo import run_demo

    return run_demo(args.out)


def cmd_execute(args: argparse.Namespace) -> int:
    from pipeline.imitation.skill import load_skill

    if args.robot != "sim":  # a malformed address or a missing calibration fails before anything connects
        from pipeline.reproduction.ur import parse_robot

        parse_robot(args.robot)
        if args.camera_json is None or not args.camera_json.is_file():
            raise UserError(f"--robot {args.robot} needs --camera-json FILE, the camera.json a hand-eye calibration "
                            f"of this cell wrote ({args.camera_json or 'none given'})")
    load_skill(args.skill_dir)  # a bad skill file fails here, before the simulator is even imported
    viewer = _rerun_log(args)
    from pipeline.reproduction.batch import print_summary, run_execute, run_real

    if args.robot != "sim":
        report = run_real(args.skill_dir, args.out, args.robot, args.camera_json, open_loop=args.open_loop,
                          force=args.force)
    else:
        from pipeline.sim.realism import RealCell

        report = run_execute(args.skill_dir, args.out, cases=args.cases, seed=args.seed, scenario=args.scenario,
                             open_loop=args.open_loop, force=args.force,
                             real=RealCell.ideal() if args.ideal_cell else RealCell())
    print_summary(report, args.out)
    if viewer is not None:
        viewer.log_execution(args.out, args.rerun)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    if args.camera not in CAMERAS_HELP:
        raise UserError(f"--camera {args.camera!r} is not a preset; valid: {', '.join(CAMERAS_HELP)}")
    if args.robot != "sim":
        from pipeline.reproduction.ur import parse_robot

        parse_robot(args.robot)
        if args.camera_json is None or not args.camera_json.is_file():
            raise UserError(f"--robot {args.robot} needs --camera-json FILE ({args.camera_json or 'none given'})")
    from pipeline.reproduction.calibrate import run_calibrate

    r = run_calibrate(args.out, seed=args.seed, camera=args.camera, poses=args.poses, robot=args.robot,
                      camera_json=args.camera_json, force=args.force)
    rows = [["views", r["views"]], ["residual (mm, deg)", f"{r['residual_mm']:.2f}, {r['residual_deg']:.3f}"],
            ["moved from the prior (mm)", f"{r['prior_off_mm']:.1f}"]]
    if "error_mm" in r:
        rows.append(["error against the truth (mm, deg)", f"{r['error_mm']:.2f}, {r['error_deg']:.3f}"])
    from pipeline.report import table

    print(table(["calibration", ""], rows))
    print(f"wrote {args.out / 'camera.json'} and {args.out / 'calibration.json'}")
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "calibrate": cmd_calibrate,
    "record": cmd_record,
    "replay": cmd_replay,
    "learn": cmd_learn,
    "execute": cmd_execute,
    "synth": cmd_synth,
    "synth-from-recordings": cmd_synth_from_recordings,
    "train-detector": cmd_train_detector,
    "demo": cmd_demo,
    "bench": cmd_bench,
}


def main(argv: list[str] | None = None, prog: str = "cli.py") -> int:
    """Parse ``argv`` (default: ``sys.argv[1:]``), run one command; returns the exit code (2: a user error)."""
    args = build_parser(prog).parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except UserError as e:
        sys.stderr.write(f"{prog} {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog} {args.command}: interrupted\n")
        return 130


def oneshot() -> int:
    """The ``oneshot`` console command (pyproject.toml): the same commands as ``python cli.py``."""
    return main(prog="oneshot")
