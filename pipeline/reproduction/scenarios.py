"""Execution scenarios: a fresh seeded cell per case — ``general``, ``clutter``, ``interference``.

    >>> case = build_case(seed=3, scenario="interference", camera=CameraConfig())
    >>> case.cell, case.layout, case.events      # events: the scenario's hooks for the Executor

* ``general``: the parts at random non-overlapping upright poses and yaws (``scene.sample_layout``);
* ``clutter``: the same plus 4–7 distractor boxes and cylinders among them (the paper's Fig. 8);
* ``interference``: general, and during one procedure a person's hand (``sim/hand.py``) reaches in
  while the robot approaches its part and moves a part that is not assembled yet (the one the robot is
  about to pick, or a later one) to another free place (the paper's Fig. 9).

This module builds the *world*: it may place and move parts with the simulator (the hand is the
simulated person). The controller still sees it only through the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.sim.bullet import set_base_T
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.hand import Hand
from pipeline.sim.robot import RobotConfig
from pipeline.sim.scene import WORK_AREA_X, WORK_AREA_Y, Layout, add_distractor, part_radius, sample_layout

SCENARIOS = ("general", "clutter", "interference")
CONTROL_HZ = 120.0  # the UR5's joint command rate (CB3: 125 Hz); 240 Hz doubled the cost of IK and F/T
LIFT_OFF_TABLE_M = 0.0003  # parts start this far above the table, so nothing starts in contact


@dataclass
class Case:
    seed: int
    scenario: str
    cell: Cell
    layout: Layout
    events: object | None


def _add_distractor(cell: Cell, d) -> int:
    return add_distractor(cell.client, d)


def allow_sleep(cell: Cell, body: int) -> None:
    """Let Bullet deactivate a part that has come to rest (it wakes on any contact with a moving body):
    ~1000 resting box contacts of the gears otherwise cost half of every physics step (measured)."""
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=cell.client)


def wake(cell: Cell, body: int) -> None:
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP, physicsClientId=cell.client)


def build_case(seed: int, scenario: str = "general", camera: CameraConfig | None = None,
               settle_s: float = 0.5) -> Case:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    rng = np.random.default_rng([seed, SCENARIOS.index(scenario)])
    cell = Cell(CellConfig(camera=camera or CameraConfig(), seed=seed, robot=RobotConfig(control_hz=CONTROL_HZ)))
    layout = sample_layout(rng, "clutter" if scenario == "clutter" else "general")
    T_lift = G.make_T(np.eye(3), [0.0, 0.0, LIFT_OFF_TABLE_M])
    for name, T in layout.T_world_part.items():
        body = cell.add_part(name, T @ T_lift, fixed=(name == "baseplate"))  # the baseplate is clamped to the bench
        allow_sleep(cell, body)
    for k, d in enumerate(layout.distractors):
        cell.bodies[f"distractor{k}"] = _add_distractor(cell, d)
    events = Interference(cell, rng) if scenario == "interference" else None
    cell.step_seconds(settle_s)
    return Case(seed, scenario, cell, layout, events)


class Interference:
    """A person's hand moves one not-yet-assembled part while the robot approaches its next pick.

    It strikes once, in a procedure drawn at random (seeded) among the first ones, at the phase
    ``approach``; the part is the one about to be picked (probability ½) or a later one."""

    def __init__(self, cell: Cell, rng: np.random.Generator, reach_s: float = 0.35, carry_s: float = 0.6,
                 retreat_s: float = 0.35):
        self.cell, self.rng = cell, rng
        self.hand = Hand(cell.client)
        self.hand.park()
        self.when = int(rng.integers(0, 4))  # procedure index
        self.pick_current = bool(rng.random() < 0.5)
        self.durations = (reach_s, carry_s, retreat_s)
        self.done = False
        self.moved: dict | None = None  # what it did (for the report)

    def at(self, phase: str, executor) -> None:
        if self.done or phase != "approach" or executor.current < self.when:
            return
        procs, i = executor.skill.procedures, executor.current
        later = [q.target for q in procs[i + 1:] if q.target in self.cell.bodies and q.target not in executor.mounted]
        name = procs[i].target if (self.pick_current or not later) else later[int(self.rng.integers(len(later)))]
        if name not in self.cell.bodies or name in executor.mounted:
            return
        self.done = True
        self._start(name)

    def _free_spot(self, name: str) -> np.ndarray | None:
        r = part_radius(name)
        others = [(self.cell.T_world(k)[:2, 3], part_radius(k) if not k.startswith("distractor") else 0.04)
                  for k in self.cell.bodies if k != name]
        others = [(xy, 0.13 if k == "baseplate" else rr) for (xy, rr), k in
                  zip(others, [k for k in self.cell.bodies if k != name])]
        for _ in range(500):
            xy = np.array([self.rng.uniform(*WORK_AREA_X), self.rng.uniform(*WORK_AREA_Y)])
            if all(np.linalg.norm(xy - q) > r + rq + 0.02 for q, rq in others):
                return xy
        return None

    def _start(self, name: str) -> None:
        cell = self.cell
        T0 = cell.T_world(name)
        xy = self._free_spot(name)
        if xy is None:
            return
        yaw = self.rng.uniform(-math.pi, math.pi)
        T1 = G.make_T(G.rot_z(yaw) @ T0[:3, :3], [xy[0], xy[1], T0[2, 3] + LIFT_OFF_TABLE_M])
        self.moved = {"part": name, "from": T0[:3, 3].round(4).tolist(), "to": T1[:3, 3].round(4).tolist()}
        fps = cell.cfg.camera.fps
        reach, carry, retreat = (max(2, int(round(d * fps))) for d in self.durations)
        grip_h = 0.5 * 0.01 if name.startswith("gear") else 0.03
        down = np.diag([1.0, -1.0, -1.0])
        T_H0 = G.make_T(down, T0[:3, 3] + [0, 0, grip_h + 0.08])
        frames = []
        for s in np.linspace(0, 1, reach):  # reach in from above
            frames.append((G.make_T(down, T_H0[:3, 3] * (1 - s) + (T0[:3, 3] + [0, 0, grip_h]) * s), None))
        for s in np.linspace(0, 1, carry):  # carry, lifted 4 cm on the way
            pos = (1 - s) * T0[:3, 3] + s * T1[:3, 3] + [0, 0, 0.04 * math.sin(math.pi * s)]
            R = G.rot_z(yaw * s) @ T0[:3, :3]
            frames.append((G.make_T(down, pos + [0, 0, grip_h]), G.make_T(R, pos)))
        for s in np.linspace(0, 1, retreat):
            frames.append((G.make_T(down, T1[:3, 3] + [0, 0, grip_h + 0.08 * s]), None))
        body = cell.bodies[name]
        state = {"k": 0}

        def hook(c: Cell) -> None:
            k = state["k"]
            if k >= len(frames):
                self.hand.park()
                c.remove_frame_hook(hook)
                return
            T_H, T_part = frames[k]
            self.hand.set(T_H, 0.07)
            if T_part is not None:
                set_base_T(body, T_part, c.client)
                p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=c.client)
                wake(c, body)
            state["k"] = k + 1

        cell.add_frame_hook(hook)
