"""A scripted human demonstrator that assembles the product once, in a given order.

    demo = Demonstrator(client, part_ids, order, rng, DemonstratorConfig())
    for event in demo.script():   # one item per physics step
        p.stepSimulation()

Per procedure (O+ onto O⊥): reach the part, grasp, lift, transport along a minimum-jerk, slightly
curved path with a slowly varying orientation, align above the reference, insert along the
reference's assembly axis, release, retreat; randomised durations, a small tremor, and a pause
of 0.5–2 s between procedures. The carried part follows the hand kinematically (its velocity is
set too, so physics sees a moving body); after release physics settles it.

``DemonstratorConfig()`` is the default person. Other people (``pipeline.sim.people``) differ in
tempo (every phase 0.5–2x as long, jittered per procedure), how fast their fingers close and open,
pauses (none at all: the next reach starts from where the hand withdrew), tremor, and habits that
the default person never shows: a hesitation mid-transport, small corrections above the hole, a
part put down and grasped again, and where they stand. Those habits are off by default and draw
nothing from the random stream, so the default person's demos stay what they were.

The demonstrator is the *simulated person*: it may read simulator state (where the parts are).
Nothing the learning system does may; what it records under gt/ is for scoring only.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.product import AssemblySpec, load_assembly, meshing_yaw, nearest_congruent
from pipeline.sim.bullet import get_base_T, set_base_T
from pipeline.sim.hand import Hand

GEAR_THICKNESS_M = 0.010


@dataclass
class DemonstratorConfig:
    dt_s: float = 1.0 / 240.0  # physics step
    reach_s: tuple[float, float] = (1.0, 1.5)
    descend_s: tuple[float, float] = (0.45, 0.6)
    close_s: float = 0.3
    lift_s: tuple[float, float] = (0.55, 0.75)
    transport_s: tuple[float, float] = (1.6, 2.4)
    align_s: tuple[float, float] = (0.35, 0.5)
    insert_s: tuple[float, float] = (0.8, 1.1)
    release_s: float = 0.3
    retreat_s: tuple[float, float] = (0.9, 1.2)
    pause_s: tuple[float, float] = (0.5, 2.0)
    lead_in_s: float = 1.0  # still scene before the first procedure
    lead_out_s: float = 1.0
    lift_m: float = 0.09
    pre_insert_m: float = 0.035
    tremor_m: float = 0.0006  # hand tremor amplitude (≈8–11 Hz), reduced during insertion
    rest_world: tuple[float, float, float] = (0.55, -0.42, 0.22)  # beside the table, the person's side
    shoulder_world: tuple[float, float, float] = (0.55, -0.75, 0.40)
    # --- habits of other people (pipeline.sim.people); the defaults are the default person's
    jitter: float = 0.0  # each procedure's phases last (1 ± jitter) x their drawn duration
    return_to_rest: bool = True  # False: after the retreat up the hand goes straight on to the next part
    hesitate_p: float = 0.0  # chance of a stop mid-transport ...
    hesitate_s: tuple[float, float] = (0.2, 1.0)  # ... of this long
    correct_p: float = 0.0  # chance of small corrections above the hole before inserting ...
    correct_m: float = 0.003  # ... of up to this far sideways (two moves, out and back)
    regrasp_p: float = 0.0  # chance that a part is put down again right after its lift and grasped anew
    grasp_yaw_rad: tuple[float, float] = (-0.4, 0.4)  # thumb→index line about the person's own x axis
    stand_rad: float = 0.0  # where the person stands: rest, shoulder and grasp yaw turned about the work area


@dataclass
class ProcedureRecord:
    """Ground truth of one procedure (scoring only)."""

    target: str
    reference: str
    i_start: int  # first physics step at which O+ moves (lift)
    i_end: int  # physics step of release
    thumb_tip_world: list[float] = field(default_factory=list)  # at grasp, before lift
    index_tip_world: list[float] = field(default_factory=list)


def min_jerk(s: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk time scaling 10s³ − 15s⁴ + 6s⁵ (Flash & Hogan 1985)."""
    return s**3 * (10 - 15 * s + 6 * s**2)


class Demonstrator:
    def __init__(self, client: int, part_ids: dict[str, int], order: list[str], rng: np.random.Generator,
                 config: DemonstratorConfig | None = None, spec: AssemblySpec | None = None):
        self.client, self.ids, self.order, self.rng = client, part_ids, list(order), rng
        self.cfg = config or DemonstratorConfig()
        self.spec = spec or load_assembly()
        self.spec.check_order(self.order)
        self.hand = Hand(client, _turned(self.cfg.shoulder_world, self.cfg.stand_rad))
        self.step_index = 0
        self.procedures: list[ProcedureRecord] = []
        self.carrying: str | None = None
        self._T_H_part = np.eye(4)
        self._tremor_phase = rng.uniform(0, 2 * math.pi, 3)
        self._tremor_freq = rng.uniform(8.0, 11.0, 3)
        self._tempo = 1.0  # this procedure's jitter factor (1 for the default person)

    # ------------------------------------------------------------------ helpers
    def _dur(self, rng_pair) -> float:
        d = float(self.rng.uniform(*rng_pair)) if isinstance(rng_pair, tuple) else float(rng_pair)
        return d * self._tempo

    def _chance(self, p_: float) -> bool:
        """A habit with probability ``p_``; 0 draws nothing (the default person's stream is unchanged)."""
        return p_ > 0 and bool(self.rng.uniform() < p_)

    def _tremor(self, scale: float) -> np.ndarray:
        t = self.step_index * self.cfg.dt_s
        return scale * self.cfg.tremor_m * np.sin(2 * math.pi * self._tremor_freq * t + self._tremor_phase)

    def _apply(self, T_H: np.ndarray, aperture: float, prev_part_T: np.ndarray | None) -> np.ndarray | None:
        self.hand.set(T_H, aperture, place=False)  # visual-only: placed once per rendered frame (record)
        if self.carrying is None:
            return None
        body = self.ids[self.carrying]
        T_part = T_H @ self._T_H_part
        set_base_T(body, T_part, self.client)
        if prev_part_T is not None:  # give physics the carried part's real velocity
            v = (T_part[:3, 3] - prev_part_T[:3, 3]) / self.cfg.dt_s
            w = G.R_to_rotvec(T_part[:3, :3] @ prev_part_T[:3, :3].T) / self.cfg.dt_s
            p.resetBaseVelocity(body, v.tolist(), w.tolist(), physicsClientId=self.client)
        return T_part

    def _move(self, T_from: np.ndarray, T_to: np.ndarray, duration: float, aperture=(0.09, 0.09),
              bulge: np.ndarray | None = None, tremor: float = 1.0) -> Iterator[None]:
        n = max(1, int(round(duration / self.cfg.dt_s)))
        q0, q1 = G.R_to_quat(T_from[:3, :3]), G.R_to_quat(T_to[:3, :3])
        prev = None
        for k in range(1, n + 1):
            s = min_jerk(k / n)
            pos = (1 - s) * T_from[:3, 3] + s * T_to[:3, 3] + self._tremor(tremor)
            if bulge is not None:
                pos = pos + math.sin(math.pi * s) * bulge
            R = G.quat_to_R(G.slerp(q0, q1, [s])[0])
            ap = (1 - s) * aperture[0] + s * aperture[1]
            prev = self._apply(G.make_T(R, pos), ap, prev)
            self.step_index += 1
            yield None

    def _hold(self, T: np.ndarray, duration: float, aperture: float = 0.09, tremor: float = 1.0) -> Iterator[None]:
        yield from self._move(T, T, duration, (aperture, aperture), tremor=tremor)

    def _rest_T(self) -> np.ndarray:
        R = G.rot_z(self.cfg.stand_rad) @ np.diag([1.0, -1.0, -1.0])  # fingers down
        return G.make_T(R, _turned(self.cfg.rest_world, self.cfg.stand_rad))

    # ------------------------------------------------------------------ grasp and goal
    def _grasp(self, name: str) -> tuple[np.ndarray, float, float]:
        """Hand pose at grasp, open and closed aperture, from the part's current pose."""
        T_wP = get_base_T(self.ids[name], self.client)
        if name.startswith("gear"):
            r_out = 0.5 * self.spec.gear_module_m * (self.spec.parts[name].teeth + 2)
            grasp_P, closed = np.array([0.0, 0.0, 0.5 * GEAR_THICKNESS_M]), 2 * r_out + 0.012
        else:
            length = 0.045 if name == "shaft1" else 0.055
            grasp_P, closed = np.array([0.0, 0.0, length - 0.012]), 0.014 + 0.016
        # Pinch across the part with the thumb→index line near the person's x axis (the default person
        # stands at the −Y side of the table), a little randomised.
        yaw_w = self.rng.uniform(*self.cfg.grasp_yaw_rad) + self.cfg.stand_rad
        x_H = np.array([math.cos(yaw_w), math.sin(yaw_w), 0.0])
        z_H = -T_wP[:3, 2]
        x_H = x_H - z_H * (x_H @ z_H)
        x_H /= np.linalg.norm(x_H)
        R_H = np.column_stack([x_H, np.cross(z_H, x_H), z_H])
        return G.make_T(R_H, G.transform_points(T_wP, grasp_P)), closed + 0.03, closed

    def _goal(self, name: str, T_wP_now: np.ndarray) -> np.ndarray:
        """Where the person puts the part: the mounted pose on the reference as it really is."""
        part = self.spec.parts[name]
        T_w_ref = get_base_T(self.ids[part.reference], self.client)
        T_goal = T_w_ref @ part.T_ref_part
        T_w_base = get_base_T(self.ids["baseplate"], self.client)
        R_bP = T_w_base[:3, :3].T @ T_wP_now[:3, :3]
        yaw_now = math.atan2(R_bP[1, 0], R_bP[0, 0])
        if part.meshes_with:  # align the teeth with the mating gear, turning as little as possible
            yaw_mesh = meshing_yaw(self.spec, name, G.invert(T_w_base) @ get_base_T(self.ids[part.meshes_with],
                                                                                    self.client))
            yaw = nearest_congruent(yaw_now, yaw_mesh, 2 * math.pi / part.teeth)
        else:  # yaw is free: a person turns the part a little on the way, not to a set angle
            yaw = yaw_now + self.rng.uniform(-0.5, 0.5)
        T_goal[:3, :3] = T_w_base[:3, :3] @ G.rot_z(yaw)
        return T_goal

    # ------------------------------------------------------------------ the script
    def script(self, max_procedures: int | None = None) -> Iterator[None]:
        """One item per physics step; ``max_procedures`` stops after the first few procedures."""
        cfg = self.cfg
        order = self.order if max_procedures is None else self.order[:max_procedures]
        T_hand = self._rest_T()
        self.hand.set(T_hand, 0.09)
        yield from self._hold(T_hand, cfg.lead_in_s)
        for k, name in enumerate(order):
            if cfg.jitter > 0:
                self._tempo = float(self.rng.uniform(1 - cfg.jitter, 1 + cfg.jitter))
            ref = self.spec.parts[name].reference
            T_grasp, ap_open, ap_closed = self._grasp(name)
            up = np.array([0.0, 0.0, cfg.lift_m])
            T_pre = T_grasp.copy()
            T_pre[:3, 3] += up
            yield from self._move(T_hand, T_pre, self._dur(cfg.reach_s), (self.hand.aperture, ap_open),
                                  bulge=np.array([0.0, 0.0, 0.04]))
            yield from self._move(T_pre, T_grasp, self._dur(cfg.descend_s), (ap_open, ap_open), tremor=0.5)
            yield from self._move(T_grasp, T_grasp, cfg.close_s, (ap_open, ap_closed), tremor=0.3)
            thumb, index = self.hand.fingertips_world()
            self._take(name, T_grasp)  # from now on the part moves with the hand
            rec = ProcedureRecord(name, ref, self.step_index, -1, thumb.tolist(), index.tolist())
            T_lift = T_grasp.copy()
            T_lift[:3, 3] += up
            yield from self._move(T_grasp, T_lift, self._dur(cfg.lift_s), (ap_closed, ap_closed))
            if self._chance(cfg.regrasp_p):
                T_lift = yield from self._put_down_and_regrasp(name, T_lift, ap_open, ap_closed)
            T_goal_part = self._goal(name, T_lift @ self._T_H_part)
            T_H_goal = T_goal_part @ G.invert(self._T_H_part)
            axis = T_goal_part[:3, 2]
            T_H_pre = T_H_goal.copy()
            T_H_pre[:3, 3] += cfg.pre_insert_m * axis
            d = T_H_pre[:3, 3] - T_lift[:3, 3]
            side = np.cross(d, [0.0, 0.0, 1.0])
            side = side / (np.linalg.norm(side) + 1e-9) * self.rng.uniform(-0.06, 0.06)
            bulge = side + np.array([0.0, 0.0, self.rng.uniform(0.02, 0.05)])
            # slightly varying orientation on the way: a small tilt that is gone at arrival
            T_mid_tilt = T_H_pre @ G.make_T(G.rotvec_to_R(self.rng.normal(0, 0.05, 3)), np.zeros(3))
            yield from self._move(T_lift, T_mid_tilt, 0.5 * self._dur(cfg.transport_s), (ap_closed,) * 2, bulge=bulge)
            if self._chance(cfg.hesitate_p):  # the person stops on the way, part in hand
                yield from self._hold(T_mid_tilt, float(self.rng.uniform(*cfg.hesitate_s)), ap_closed)
            yield from self._move(T_mid_tilt, T_H_pre, 0.5 * self._dur(cfg.transport_s), (ap_closed,) * 2)
            yield from self._hold(T_H_pre, self._dur(cfg.align_s), ap_closed, tremor=0.3)
            if self._chance(cfg.correct_p):  # not quite above the hole: a small shift out and back
                off = np.array([*self.rng.normal(0, 1, 2), 0.0])
                off *= self.rng.uniform(0.3, 1.0) * cfg.correct_m / (np.linalg.norm(off) + 1e-12)
                T_off = T_H_pre.copy()
                T_off[:3, 3] += off
                yield from self._move(T_H_pre, T_off, self._dur((0.2, 0.35)), (ap_closed,) * 2, tremor=0.3)
                yield from self._move(T_off, T_H_pre, self._dur((0.2, 0.35)), (ap_closed,) * 2, tremor=0.3)
            T_H_in = T_H_goal.copy()
            T_H_in[:3, 3] += 0.0005 * axis
            yield from self._move(T_H_pre, T_H_in, self._dur(cfg.insert_s), (ap_closed,) * 2, tremor=0.0)
            self._let_go(name)  # the part is left to physics, still at rest
            rec.i_end = self.step_index
            self.procedures.append(rec)
            yield from self._move(T_H_in, T_H_in, cfg.release_s, (ap_closed, ap_open), tremor=0.3)
            T_up = T_H_in.copy()
            T_up[:3, 3] += np.array([0.0, 0.0, cfg.lift_m])
            yield from self._move(T_H_in, T_up, 0.4 * self._dur(cfg.retreat_s), (ap_open, ap_open))
            last = k == len(order) - 1
            if cfg.return_to_rest or last:
                T_hand = self._rest_T()
                yield from self._move(T_up, T_hand, 0.6 * self._dur(cfg.retreat_s), (ap_open, 0.09))
                if not last:
                    yield from self._hold(T_hand, self._dur(cfg.pause_s))
            else:  # no pause: the next reach starts from where the hand withdrew
                T_hand = T_up
        yield from self._hold(T_hand, cfg.lead_out_s)

    def _take(self, name: str, T_H: np.ndarray) -> None:
        T_wP = get_base_T(self.ids[name], self.client)
        self._T_H_part = G.invert(T_H) @ T_wP
        self.carrying = name

    def _let_go(self, name: str) -> None:
        p.resetBaseVelocity(self.ids[name], [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        # awake, so that it settles the last half millimetre (a recorder may let resting bodies sleep)
        p.changeDynamics(self.ids[name], -1, activationState=p.ACTIVATION_STATE_WAKE_UP,
                         physicsClientId=self.client)
        self.carrying = None

    def _put_down_and_regrasp(self, name: str, T_lift: np.ndarray, ap_open: float,
                              ap_closed: float) -> Iterator[None]:
        """The part goes back onto the table up to 1 cm from where it was taken (a gap of 1.5 cm separates
        the layout's parts), the fingers open and close on it again, and it is lifted anew; returns the new
        lift pose (``yield from`` gives it)."""
        cfg = self.cfg
        T_down = T_lift.copy()
        T_down[:3, 3] -= np.array([0.0, 0.0, cfg.lift_m - 0.0005])  # half a millimetre above where it stood
        T_down[:3, 3] += np.array([*self.rng.uniform(-0.007, 0.007, 2), 0.0])
        yield from self._move(T_lift, T_down, self._dur(cfg.lift_s), (ap_closed, ap_closed), tremor=0.5)
        self._let_go(name)
        yield from self._move(T_down, T_down, cfg.release_s, (ap_closed, ap_open), tremor=0.3)
        yield from self._hold(T_down, float(self.rng.uniform(0.2, 0.6)), ap_open, tremor=0.5)
        yield from self._move(T_down, T_down, cfg.close_s, (ap_open, ap_closed), tremor=0.3)
        self._take(name, T_down)
        T_up = T_down.copy()
        T_up[:3, 3] += np.array([0.0, 0.0, cfg.lift_m])
        yield from self._move(T_down, T_up, self._dur(cfg.lift_s), (ap_closed, ap_closed))
        return T_up


def _turned(xyz, angle: float, centre=(0.52, 0.0)) -> tuple[float, float, float]:
    """A point of the person's side turned by ``angle`` (rad) about the vertical through the work area's centre."""
    if angle == 0.0:
        return tuple(float(v) for v in xyz)
    c = np.asarray(centre, float)
    xy = G.rot_z(angle)[:2, :2] @ (np.asarray(xyz[:2], float) - c) + c
    return float(xy[0]), float(xy[1]), float(xyz[2])
