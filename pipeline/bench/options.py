"""The options of each benchmark, in one table: a command-line flag of ``bench NAME``, an environment variable as a
fallback, a default.

    $ python cli.py bench execute --cases 2 --workers 2 --json runs/bench/execute_small.json
    $ EXEC_BENCH_CASES=2 python cli.py bench execute --json …      # the same, from the environment
    >>> value("execute", "cases")          # the flag's value if given, else the environment's, else the default

The table imports nothing heavy, so ``--help`` lists every option without loading a bench. A bench module reads its
settings with :func:`value` when it runs (not at import), and :func:`pipeline.bench.run_bench` sets the flags given
on the command line for that run and writes them into the result JSON (``options``), so a figure says how it was
made.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from pipeline.errors import UserError


@dataclass(frozen=True)
class BenchOption:
    name: str  # the flag is --<name with - for _>
    env: str  # the environment variable read when the flag is not given
    type: type
    default: object
    help: str
    choices: tuple | None = None

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


def _cores() -> int:
    return min(2, os.cpu_count() or 1)


def _ray(env: str, what: str) -> BenchOption:
    return BenchOption("ray", env, str, None,
                       f"Ray address for the {what}: auto, local or host:port (pipeline/jobs.py); default: local "
                       "processes")


OPTIONS: dict[str, tuple[BenchOption, ...]] = {
    "execute": (
        BenchOption("cases", "EXEC_BENCH_CASES", int, None,
                    "layouts per scenario (default: general 8, clutter 6, interference 6)"),
        BenchOption("open_cases", "EXEC_BENCH_OPEN_CASES", int, None,
                    "run the open-loop ablation on the first N layouts of each scenario (default: all of them)"),
        BenchOption("workers", "EXEC_BENCH_WORKERS", int, _cores(), "cases run side by side, one process each"),
        _ray("EXEC_BENCH_RAY", "cases"),
        BenchOption("ideal_cell", "EXEC_BENCH_IDEAL_CELL", bool, False,
                    "cases in a perfect cell (the true camera pose, the exact wrist force, the rendered image) instead "
                    "of one with a calibration error, a real F/T sensor and a real camera's image "
                    "(pipeline/sim/realism.py)"),
    ),
    "safety": (
        BenchOption("seeds", "SAFETY_BENCH_SEEDS", int, 8, "layouts per phase the obstacle is put in"),
    ),
    "people": (
        BenchOption("demos", "PEOPLE_BENCH_DEMOS", int, 24,
                    "test demos (12 give every style twice and every camera three times, 24 every style on every "
                    "camera)"),
        BenchOption("dev", "PEOPLE_BENCH_DEV", int, 3, "development demos that tune each peer's main parameter"),
        BenchOption("default_demos", "PEOPLE_BENCH_DEFAULT", int, 4,
                    "demos of the default person on the default camera (scored in their own row)"),
        BenchOption("exec_cases", "PEOPLE_BENCH_EXEC_CASES", int, 0,
                    "also execute three persons' skills closed loop on this many layouts each (0: no execution)"),
        BenchOption("prepare_only", "PEOPLE_BENCH_PREPARE_ONLY", bool, False,
                    "record and replay the demos into the cache only; a later run scores them"),
        BenchOption("workers", "PEOPLE_BENCH_WORKERS", int, _cores(), "demos prepared (and cases run) side by side"),
        _ray("PEOPLE_BENCH_RAY", "demos and cases"),
    ),
    "segmentation": (
        BenchOption("dev", "SEG_BENCH_DEV", int, 3, "development demos that tune each peer's main parameter"),
        BenchOption("test", "SEG_BENCH_TEST", int, 10, "test demos scored"),
        BenchOption("workers", "SEG_BENCH_WORKERS", int, _cores(), "demos recorded and replayed side by side"),
        _ray("SEG_BENCH_RAY", "demos"),
    ),
    "pipeline": (
        BenchOption("cases", "PIPELINE_BENCH_CASES", int, 2, "general layouts the learned skill is executed on"),
    ),
    "speed": (
        BenchOption("cases", "SPEED_BENCH_CASES", int, 3, "closed-loop general layouts executed"),
        BenchOption("top", "SPEED_BENCH_TOP", int, 20, "functions kept from each stage's profile"),
    ),
    "tracker": (
        BenchOption("boxes", "TRACKER_BENCH_BOXES", str, "detector",
                    "where the tracker's boxes come from: the trained detector, or the simulator's masks (gt, an "
                    "upper bound)", choices=("detector", "gt")),
    ),
    "detector": (
        BenchOption("weights", "DETECTOR_BENCH_WEIGHTS", str, None,
                    "weights file to score (default: the committed default weights)"),
    ),
}

_given: dict[tuple[str, str], object] = {}


def find(bench: str, name: str) -> BenchOption:
    for opt in OPTIONS.get(bench, ()):
        if opt.name == name:
            return opt
    raise KeyError(f"bench {bench} has no option {name}")


def _parse(opt: BenchOption, text: str, where: str):
    try:
        if opt.type is bool:
            if text.strip().lower() in ("1", "true", "yes", "on"):
                return True
            if text.strip().lower() in ("0", "false", "no", "off", ""):
                return False
            raise ValueError(text)
        v = opt.type(text)
    except ValueError:
        raise UserError(f"{where}={text!r}: want {'0 or 1' if opt.type is bool else opt.type.__name__}") from None
    if opt.choices and v not in opt.choices:
        raise UserError(f"{where}={text!r}: valid: {', '.join(opt.choices)}")
    if isinstance(v, int) and not isinstance(v, bool) and v < 0:
        raise UserError(f"{where}={text!r}: must not be negative")
    return v


def value(bench: str, name: str):
    """The option's value for this run: the command-line flag, else the environment variable, else the default."""
    opt = find(bench, name)
    if (bench, name) in _given:
        return _given[(bench, name)]
    text = os.environ.get(opt.env)
    return opt.default if text is None else _parse(opt, text, opt.env)


def set_given(bench: str, values: dict) -> dict:
    """Take the flags given for this run (name → value; None: not given). Returns the options in effect."""
    _given.clear()
    for name, v in values.items():
        opt = find(bench, name)
        if v is not None:
            if isinstance(v, int) and not isinstance(v, bool) and v < 0:
                raise UserError(f"{opt.flag} {v}: must not be negative")
            _given[(bench, name)] = v
    return {opt.name: value(bench, opt.name) for opt in OPTIONS.get(bench, ())}


def help_text(opt: BenchOption) -> str:
    """The flag's --help: what it does, its default (where the help does not say it) and its environment variable."""
    if opt.default is None:
        return f"{opt.help}; environment variable {opt.env}"
    shown = "off" if opt.default is False else opt.default
    return f"{opt.help} (default: {shown}); environment variable {opt.env}"
