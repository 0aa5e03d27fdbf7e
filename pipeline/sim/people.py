"""A population of demonstrators: named people and random draws from documented ranges.

    >>> from pipeline.sim.people import person
    >>> cfg = person("brisk")                                   # a DemonstratorConfig
    >>> cfg = person("random", np.random.default_rng(7))        # one draw from POPULATION

``record --person NAME|random`` picks one. ``default`` is ``DemonstratorConfig()`` itself, so the
figures measured with it stay comparable. Every other person is described by a few numbers a
person really differs in (POPULATION gives each one's range, in what the person does):

* tempo: every phase (reach, descend, lift, transport, align, insert, retreat) takes 0.5–2x as
  long as the default person's, drawn once per demo, and each procedure varies by ±15 % on top;
* fingers close on a part in 0.15–0.6 s and open to let go in 0.15–0.5 s;
* between procedures the hand rests 0–3.5 s beside the table; a person who never pauses (0 s)
  does not go back to rest either: the next reach starts where the hand withdrew above the part
  it just placed;
* tremor of 0–1.5 mm (8–11 Hz);
* habits: a stop of 0.2–1 s mid-transport, part in hand; a small shift (≤ 4 mm) above the hole
  and back before inserting; now and then a part put back on the table right after its lift and
  grasped again; standing up to 0.5 rad (about 30°) further round the table, and a wider spread
  of grasp angles (reaching across a part from more sides).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.errors import UserError
from pipeline.sim.demonstrator import DemonstratorConfig

TIMED_PHASES = ("reach_s", "descend_s", "lift_s", "transport_s", "align_s", "insert_s", "retreat_s")


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float
    what: str

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.lo, self.hi))

    def holds(self, x: float) -> bool:
        return self.lo - 1e-12 <= x <= self.hi + 1e-12


# The population a user may bring (DESIGN.md "Who demonstrates"): each knob's range.
POPULATION: dict[str, Range] = {
    "tempo": Range(0.5, 2.0, "every phase's duration as a multiple of the default person's"),
    "jitter": Range(0.0, 0.15, "a procedure's phases last (1 ± jitter) x the person's tempo"),
    "close_s": Range(0.15, 0.6, "fingers closing on a part, s"),
    "release_s": Range(0.15, 0.5, "fingers opening to let go, s"),
    "pause_s": Range(0.0, 3.5, "rest between procedures, s (0: no rest, the next reach starts at once)"),
    "tremor_m": Range(0.0, 0.0015, "hand tremor amplitude, m"),
    "hesitate_p": Range(0.0, 0.6, "chance of a 0.2-1 s stop mid-transport"),
    "correct_p": Range(0.0, 0.6, "chance of a small correction above the hole"),
    "correct_m": Range(0.001, 0.004, "size of that correction, m"),
    "regrasp_p": Range(0.0, 0.2, "chance of putting the part down and grasping it again"),
    "grasp_yaw_half_rad": Range(0.4, 1.0, "half-spread of grasp angles about the person's own axis, rad"),
    "stand_rad": Range(-0.5, 0.5, "where the person stands, turned about the work area, rad"),
}


def make_person(tempo: float = 1.0, jitter: float = 0.0, close_s: float = 0.3, release_s: float = 0.3,
                pause_s: float | None = None, tremor_m: float = 0.0006, hesitate_p: float = 0.0,
                correct_p: float = 0.0, correct_m: float = 0.003, regrasp_p: float = 0.0,
                grasp_yaw_half_rad: float = 0.4, stand_rad: float = 0.0) -> DemonstratorConfig:
    """A person from the population's knobs (POPULATION); ``pause_s`` None keeps the default 0.5-2 s rests,
    a number gives rests of that length ±0.25 s (0: none, and no return to rest)."""
    base = DemonstratorConfig()
    cfg = replace(base, **{ph: tuple(tempo * v for v in getattr(base, ph)) for ph in TIMED_PHASES},
                  jitter=jitter, close_s=close_s, release_s=release_s, tremor_m=tremor_m, hesitate_p=hesitate_p,
                  correct_p=correct_p, correct_m=correct_m, regrasp_p=regrasp_p,
                  grasp_yaw_rad=(-grasp_yaw_half_rad, grasp_yaw_half_rad), stand_rad=stand_rad)
    if pause_s is not None:
        lo, hi = max(0.0, pause_s - 0.25), min(POPULATION["pause_s"].hi, pause_s + 0.25)
        cfg = replace(cfg, pause_s=(0.0, 0.0) if pause_s == 0 else (lo, hi), return_to_rest=pause_s > 0)
    return cfg


# Named people: the default, the ends of the ranges, and the habits.
PEOPLE = {
    "default": DemonstratorConfig,
    # about 0.6x as long, quick fingers, short rests (a demo of ~30 s)
    "brisk": lambda: make_person(tempo=0.6, jitter=0.1, close_s=0.18, release_s=0.2, pause_s=0.3),
    # the paper's teacher: the whole task without any pause
    "no_pause": lambda: make_person(tempo=0.8, jitter=0.1, close_s=0.25, release_s=0.25, pause_s=0.0),
    # the quick end of every range at once
    "hurried": lambda: make_person(tempo=0.5, jitter=0.15, close_s=0.15, release_s=0.15, pause_s=0.0,
                                   tremor_m=0.001),
    # the slow end: twice as long, slow fingers, long rests, a shaky hand
    "slow": lambda: make_person(tempo=2.0, jitter=0.1, close_s=0.6, release_s=0.5, pause_s=3.25, tremor_m=0.0015),
    # the habits: stops on the way, corrects above the hole, puts parts down again, stands elsewhere
    "hesitant": lambda: make_person(tempo=1.2, jitter=0.15, close_s=0.45, release_s=0.35, pause_s=1.5,
                                    tremor_m=0.001, hesitate_p=0.6, correct_p=0.6, correct_m=0.004, regrasp_p=0.2,
                                    grasp_yaw_half_rad=1.0, stand_rad=0.4),
}
PERSON_NAMES = (*PEOPLE, "random")


def sample_person(rng: np.random.Generator) -> tuple[DemonstratorConfig, dict[str, float]]:
    """One person drawn from POPULATION (uniform in each knob; no pause at all for one person in five);
    returns the config and the drawn knobs."""
    knobs = {k: r.draw(rng) for k, r in POPULATION.items()}
    if rng.uniform() < 0.2:
        knobs["pause_s"] = 0.0
    return make_person(**knobs), knobs


def person(name: str, rng: np.random.Generator | None = None) -> DemonstratorConfig:
    """The named person, or a random one (``rng`` needed); UserError listing the valid names otherwise."""
    if name == "random":
        if rng is None:
            raise ValueError("person('random') needs an rng")
        return sample_person(rng)[0]
    if name not in PEOPLE:
        raise UserError(f"unknown person {name!r}; valid: {', '.join(PERSON_NAMES)}")
    return PEOPLE[name]()
