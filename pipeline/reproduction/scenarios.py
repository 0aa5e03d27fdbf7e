"""Execution scenarios: a fresh seeded cell per case — ``general``, ``clutter``, ``interference``.

    >>> case = build_case(seed=3, scenario="interference", camera=CameraConfig())
    >>> case.cell, case.layout, case.events      # events: the scenario's hooks for the Executor
    >>> build_case(3, real=RealCell.ideal())     # a perfect calibration and F/T sensor (default: RealCell())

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
from pipeline.sim.realism import RealCell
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
               settle_s: float = 0.5, real: RealCell | None = None) -> Case:
    """The cell of case ``seed``: its layout, and the imperfections of ``real`` (default ``RealCell()``: a
    calibration error and a real wrist sensor, both drawn from the seed; pipeline/sim/realism.py)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    rng = np.random.default_rng([seed, SCENARIOS.index(scenario)])
    real = RealCell() if real is None else real
    camera = camera or CameraConfig()
    T_base_cam = camera.to_json_dict()["T_base_cam"]  # the robot base is the world's origin in every case
    cell = Cell(CellConfig(camera=camera, seed=seed, calibration_error=real.calibration_error(seed, T_base_cam),
                           image=real.image,
                           robot=RobotConfig(control_hz=CONTROL_HZ, ft_model=real.ft_model(seed))))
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


BOX_PHASES = ("approach", "descend", "lift", "transport", "align", "retreat", "home")
FINGER_PHASES = ("close", "insert", "release", "settle", "press")
# an obstacle that the arm's links meet, not the gripper: the wrist sensor cannot feel it (name → executor phase)
ARM_PHASES = {"forearm": "transport"}
SAFETY_PHASES = BOX_PHASES + FINGER_PHASES + tuple(ARM_PHASES)


class ObstacleAt:
    """An obstacle that appears once, in a given phase of the execution (the safety bench and its tests).

    * a phase that moves the arm (``BOX_PHASES``): a fixed 4 cm box appears ahead of the gripper on its way,
      ``gap_m`` clear of the arm and the part it holds, once the TCP has moved ``after_m`` in that phase;
    * a phase where the arm stands still or creeps (``FINGER_PHASES``): a person's fingertip (a 2 cm cube of
      0.1 kg, pulled by a force-limited constraint, at most ``push_n``) comes from beside the gripper at
      ``finger_speed_m_s`` and pushes a finger until it is ``press_in_m`` past where it first touched; it is
      withdrawn ``finger_s`` after the touch. At the release it waits, still, 3 mm beside the finger, where the
      opening finger goes; at the close a 6 mm fingertip waits 1 mm inside a pad, in the way of the closing pad;
    * ``forearm`` (``ARM_PHASES``): in the transport, a person stands in the forearm's way (a fixed 4 cm box
      ``gap_m`` ahead of it), where the wrist sensor feels nothing and only the arm's own protective stop can stop
      it; bumped, the person steps away ``finger_s`` later.

    A control hook of the robot places it (every control period), so it appears whatever loop is running.
    ``at(phase, executor)`` is the executor's event hook; ``placed`` tells when and where it appeared."""

    def __init__(self, cell: Cell, phase: str, procedure: int = 0, after_m: float = 0.005, gap_m: float = 0.01,
                 push_n: float = 40.0, finger_speed_m_s: float = 0.05, press_in_m: float = 0.005,
                 finger_s: float = 1.0, rng=None):
        if phase not in SAFETY_PHASES:
            raise ValueError(f"unknown phase {phase!r}; valid: {', '.join(SAFETY_PHASES)}")
        self.cell, self.phase, self.procedure = cell, phase, procedure
        self.watch_phase = ARM_PHASES.get(phase, phase)  # the executor's phase in which it appears
        self.after_m, self.gap_m, self.push_n = after_m, gap_m, push_n
        self.finger_speed_m_s, self.press_in_m, self.finger_s = finger_speed_m_s, press_in_m, finger_s
        self._speed = finger_speed_m_s
        self.rng = rng or np.random.default_rng(0)
        self.placed: dict | None = None
        self.body: int | None = None
        self._ex = None
        self._start: np.ndarray | None = None
        self._last: np.ndarray | None = None
        self._finger: dict | None = None
        cell.robot.add_control_hook(self._tick)

    def at(self, phase: str, executor) -> None:
        self._ex = executor

    def _tcp(self) -> np.ndarray:
        return self.cell.robot.T_world_tcp()

    def _tick(self) -> None:
        ex = self._ex
        if ex is None or ex.current != self.procedure:
            return
        if self._finger is not None:
            self._push()
            return
        if self.phase in ARM_PHASES and self.placed is not None:
            self._withdraw_arm_box()
            return
        if self.placed is not None or ex.monitor.phase != self.watch_phase:
            self._start = None
            return
        T = self._tcp()
        if self.phase in ARM_PHASES:
            self._tick_arm(T)
            return
        if self._start is None:
            self._start, self._last = T[:3, 3].copy(), T[:3, 3].copy()
            if self.phase in FINGER_PHASES:
                self._place_finger(T)
            return
        v = T[:3, 3] - self._last
        self._last = T[:3, 3].copy()
        if np.linalg.norm(T[:3, 3] - self._start) >= self.after_m and np.linalg.norm(v) > 1e-6:
            # towards where the motion in progress ends (the servo's goal), else along the way it goes now
            goal = getattr(ex.servo, "goal", None)
            to_goal = None if goal is None else (self.cell.robot.T_world_base @ goal)[:3, 3] - T[:3, 3]
            if to_goal is not None and np.linalg.norm(to_goal) > 0.02:
                self._place_box(T, to_goal / np.linalg.norm(to_goal), float(np.linalg.norm(to_goal)))
            else:
                self._place_box(T, v / np.linalg.norm(v), 0.3)

    def _tick_arm(self, T_tcp: np.ndarray) -> None:
        """Once the TCP has moved ``after_m`` in the phase and the forearm moves, a box ahead of the forearm."""
        r = self.cell.robot
        link = r.arm_joints[2]  # the elbow joint's child: the forearm
        at = np.asarray(p.getLinkState(r.body, link, physicsClientId=self.cell.client)[0])
        if self._start is None:
            self._start, self._last = T_tcp[:3, 3].copy(), at
            return
        v, self._last = at - self._last, at
        if np.linalg.norm(T_tcp[:3, 3] - self._start) < self.after_m or np.linalg.norm(v) < 1e-5:
            return
        self._box_ahead(at, v / np.linalg.norm(v), 0.3, "box at the forearm", beside_gripper=False)

    def _withdraw_arm_box(self) -> None:
        if self.body is None:
            return
        c = self.cell.client
        # the simulated person in the forearm's way (the world side, like Interference): never read by the executor
        if "t_touch" not in self.placed and p.getContactPoints(self.body, self.cell.robot.body, physicsClientId=c):
            self.placed["t_touch"] = round(self.cell.t_s, 4)
        if "t_touch" in self.placed and self.cell.t_s - self.placed["t_touch"] > self.finger_s:
            p.removeBody(self.body, physicsClientId=c)
            self.body = None

    def _clear(self, body: int, gap: float) -> bool:
        c = self.cell.client
        others = [self.cell.robot.body, *self.cell.bodies.values()]
        return not any(p.getClosestPoints(body, o, gap, physicsClientId=c) for o in others)

    def _inside_gripper(self, pos: np.ndarray, margin: float) -> bool:
        """``pos`` within the bounding box of the gripper (grown by ``margin``): between the open fingers."""
        r, c = self.cell.robot, self.cell.client
        boxes = np.array([p.getAABB(r.body, link, physicsClientId=c) for link in r.gripper_links])
        lo, hi = boxes[:, 0].min(axis=0) - margin, boxes[:, 1].max(axis=0) + margin
        return bool(np.all(pos > lo) and np.all(pos < hi))

    def _place_box(self, T_tcp: np.ndarray, ahead: np.ndarray, reach_m: float) -> None:
        """The nearest place ahead (within ``reach_m``, the rest of the motion) that is ``gap_m`` clear of everything
        and outside the gripper's envelope. Going up, the wrist leads: the box stands 6 cm to the side of the wrist,
        over the gripper's wide top, where the wrist sensor feels it (a contact on the arm's own links is for the
        robot's joint-torque stop, not this watch)."""
        side = 0.06 * T_tcp[:3, 1] if ahead[2] > 0.7 else np.zeros(3)
        self._box_ahead(T_tcp[:3, 3] + side, ahead, max(reach_m, 0.05), "box", beside_gripper=True)

    def _box_ahead(self, start: np.ndarray, ahead: np.ndarray, reach_m: float, kind: str,
                   beside_gripper: bool) -> None:
        """A fixed 4 cm box at the first place from ``start`` along ``ahead`` (within ``reach_m``, 2.5 mm steps) that
        is ``gap_m`` clear of everything (and, ``beside_gripper``, outside the gripper's envelope); standing on the
        table where the way leads into it."""
        c, half = self.cell.client, 0.02
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half] * 3, rgbaColor=[0.3, 0.3, 0.3, 1],
                                  physicsClientId=c)
        self.body = p.createMultiBody(0, col, vis, start.tolist(), physicsClientId=c)
        pos = start
        for s in np.arange(0.0, reach_m, 0.0025):
            pos = start + s * ahead
            if pos[2] <= half:  # the way leads into the table: stand the box on it, ahead
                pos[2] = half + 1e-4
            p.resetBasePositionAndOrientation(self.body, pos.tolist(), [0, 0, 0, 1], physicsClientId=c)
            if self._clear(self.body, self.gap_m) and not (beside_gripper and self._inside_gripper(pos, half)):
                break
        self.placed = {"phase": self.phase, "kind": kind, "t_s": round(self.cell.t_s, 4),
                       "at": np.round(pos, 4).tolist(), "ahead": np.round(ahead, 3).tolist()}

    def _place_finger(self, T_tcp: np.ndarray) -> None:
        """The fingertip starts 2 cm beside the gripper's finger, level with the TCP, and comes along Y_tcp."""
        c, half = self.cell.client, 0.01
        side = T_tcp[:3, 1] * (1.0 if self.rng.random() < 0.5 else -1.0)
        gap = self.cell.robot.finger_gap_m()
        # the finger's outer face is 18 mm out from its joint; at the release the fingertip waits 3 mm beside it,
        # where the opening finger goes (opening into an obstacle), else it comes from 1 cm away
        clear = 0.003 if self.phase == "release" else 0.01
        if self.phase in ("release", "close"):
            self._speed = 0.0
        pos = T_tcp[:3, 3] + side * (0.5 * gap + 0.018 + half + clear)
        if self.phase == "close":  # something small in the way of the closing pad, 1 mm inside it, still
            half = 0.003
            pos = T_tcp[:3, 3] + side * (0.5 * gap - 0.001 - half)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half] * 3, rgbaColor=[0.85, 0.65, 0.55, 1],
                                  physicsClientId=c)
        self.body = p.createMultiBody(0.1, col, vis, pos.tolist(), physicsClientId=c)
        cid = p.createConstraint(self.body, -1, -1, -1, p.JOINT_POINT2POINT, [0, 0, 0], [0, 0, 0], pos.tolist(),
                                 physicsClientId=c)
        p.changeConstraint(cid, pos.tolist(), maxForce=self.push_n, physicsClientId=c)
        self._finger = {"cid": cid, "target": pos.copy(), "dir": -side, "touched": None}
        self.placed = {"phase": self.phase, "kind": "finger", "t_s": round(self.cell.t_s, 4),
                       "at": np.round(pos, 4).tolist(), "ahead": np.round(-side, 3).tolist()}

    def _push(self) -> None:
        f, c = self._finger, self.cell.client
        # the simulated person's own fingertip (the world side, like Interference): never read by the executor
        pos = np.asarray(p.getBasePositionAndOrientation(self.body, physicsClientId=c)[0])
        if f["touched"] is None and p.getContactPoints(self.body, self.cell.robot.body, physicsClientId=c):
            f["touched"], f["t_touch"] = pos.copy(), self.cell.t_s
        if f["touched"] is not None and self.cell.t_s - f["t_touch"] > self.finger_s:  # the person withdraws
            p.removeConstraint(f["cid"], physicsClientId=c)
            p.removeBody(self.body, physicsClientId=c)
            self._finger, self.body = None, None
            return
        v = self._speed * self.cell.robot.dt
        if f["touched"] is not None:
            limit = f["touched"] + self.press_in_m * f["dir"] * (self._speed > 0)
            f["target"] = f["target"] + np.clip(limit - f["target"], -v, v)
        else:
            f["target"] = f["target"] + v * f["dir"]
        p.changeConstraint(f["cid"], f["target"].tolist(), maxForce=self.push_n, physicsClientId=c)
