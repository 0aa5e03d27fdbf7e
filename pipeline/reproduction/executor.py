"""Closed-loop execution of a learned skill on the simulated UR5 (Algorithm 2 of the paper, extended).

    >>> ex = Executor(cell, observer, skill, ExecConfig(closed_loop=True))
    >>> outcome = ex.run_procedure(0)        # ProcedureOutcome: status, reason, collision, timings

Per procedure i (O+ = target, O⊥ = reference), with only camera observations and the robot's own
joints and wrist F/T, ``_run`` goes through the phases of Algorithm 2, each a method that reads and
refines one :class:`~pipeline.reproduction.belief.Belief`:

    _observe_scene   observe O+ and O⊥ (and the plate, the mate)       ─► Belief: T_base_ref, goal, seen
    pick             grasp plan ─► hover, [re-observe O+] ─► descend, close (20 N), lift
                     ─► tare F/T ("the value after the grasp")          ─► T_part_tcp = the grasp
    _look_in_hand    [observe O+ in the hand (hint: FK · grasp) and O⊥] ─► T_part_tcp, T_base_ref, goal
    _transport       DA-DMP from the observed O+-in-O⊥ pose to the goal, Eq. (21) every control period,
                     [final fraction: re-observe, goal filtering through the DMP's set_goal]
    _align           onto the axis above the seat [twice, from fresh estimates]
    _insert          F/T-guided compliant insertion (+ tooth-phase search)
    _release         open, retreat [, a gear seen high on its seat is pressed home]

[…] = closed loop only; ``closed_loop=False`` is the paper's ablation without re-observation after grasp.
Eq. (21): T_base_tcp(t) = T_base_ref · T_ref_part(t) · T_part_tcp, T_base_ref = T_base_cam · T_cam_ref from
the camera, and T_part_tcp (the TCP in O+'s frame) measured in the hand as (T_base_cam · T_cam_part)⁻¹ ·
T_base_tcp(FK). A wrist force change over 10 N from the value after the grasp at any time is a collision.
The watch (safety.py) reads every control period of every motion, gripper action, observation and wait,
and stops the arm itself; the reaction opens the gripper (force-limited), backs off and retreats upward,
all watched. Then the camera decides: a part seen seated is mounted ("seated; contact during release,
handled") and what depends on it goes on; a part seen standing on the table is picked again
(``ExecConfig.retries``); otherwise the procedure failed. A part stuck above its seat is lifted clear,
looked at again and inserted again before it is let go (``ExecConfig.reinsertions``). Where O+ goes and the
heights around it are in goal.py; the priors that turn estimates into beliefs in belief.py.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from pipeline import geometry as G
from pipeline.product import load_assembly
from pipeline.reproduction.belief import Belief, in_hand_pose, jaw_centred, on_table
from pipeline.reproduction.goal import (
    above_floor,
    clear_height,
    contact_heights,
    engage_height,
    goal_pose,
    mounted_near_goal,
    path_floor,
    supports,
)
from pipeline.reproduction.grasp import part_shape, plan_grasp, plan_press, surface_beside
from pipeline.reproduction.hardware import ProtectiveStop
from pipeline.reproduction.insertion import InsertConfig, InsertResult, insert, press_down
from pipeline.reproduction.motion import COLLISION, OK, Servo
from pipeline.reproduction.observer import Observer, PoseAverager, observe_averaged, snap_upright
from pipeline.reproduction.safety import COLLISION_THRESHOLD_N, ForceMonitor

# Phases in which the fingers are around or on a part (at the pick, engaged on its shaft, pressing it, opened around
# it at the release and as the retreat starts): a reaction backs off back along the approach axis there, as a move
# across it would drag the fingers into the part (see _react)
AXIAL_PHASES = ("open", "close", "insert", "press", "release", "retreat")

UP = np.array([0.0, 0.0, 1.0])
log = logging.getLogger(__name__)


@dataclass
class ExecConfig:
    closed_loop: bool = True
    collision_threshold_n: float = COLLISION_THRESHOLD_N
    stop_after_failure: bool = False  # False: go on with the next procedure
    grip_force_n: float = 20.0
    hover_m: float = 0.10  # pre-grasp and lift height along the part axis (clutter is up to 8 cm tall)
    transfer_s: float = 1.5
    descend_speed_m_s: float = 0.12  # to/from the hover, down to final_m above the grasp
    final_speed_m_s: float = 0.03  # the last final_m before the grasp, the first after it
    final_m: float = 0.02
    approach_speed_m_s: float = 0.05
    observe_n: int = 3  # static observations fused (closed loop)
    online_period_s: float = 0.5  # re-observation period during the final approach (closed loop)
    final_fraction: float = 0.4  # the last part of the DMP during which it re-observes
    floor_blend_m: float = 0.01  # the transport brakes onto its floor over ~2 cm (goal.above_floor)
    reobserve_move_m: float = 0.003  # O+ moved more than this at the pre-grasp hover: plan again
    snap_goal_to_cad: bool = True  # a learned goal within 4 mm / 5° of the CAD mounted pose is refined to it
    upright_prior_deg: float = 3.0
    # A shaft this robot mounted stands upright in its hole: a tilt estimated below this is the camera's (_ref_pose)
    mounted_upright_deg: float = 8.0
    table_upright_deg: float = 15.0  # the part to pick, standing on the table, is snapped upright within this
    # Closed loop: a gear let go to slide home is looked at once the arm is up; found more than press_above_m high
    # or press_tilt_deg tilted on its seat (wedged on its shaft, one side on its mate's teeth: 4.9 mm high, 6.5°),
    # the open fingers, straddling the shaft, push it down (press_force_n), up to press_tries times
    # (tests/reproduction/test_executor.py::test_a_gear_left_high_on_its_shaft_is_pressed_home)
    press_check: bool = True
    press_above_m: float = 0.0015
    press_tilt_deg: float = 2.5
    press_force_n: float = 6.0
    press_tries: int = 2
    jaw_centring: bool = True  # the grasp plan: a round part's axis is on the jaws' centre line (belief.jaw_centred)
    # ... and the part as the camera sees it in the hand (see _in_hand): off, the offset it is seen at is kept
    jaw_centring_in_hand: bool = False
    in_hand_fuse_m: float = 0.03  # the part in the hand is averaged over estimates taken this close (see _fuse)
    grasp_depth_prior: bool = True  # in the hand, the part's position along the approach axis is the grasp's
    engage_margin_m: float = 0.006
    release_engaged_m: float = 0.004  # a part this deep on its shaft / in its hole is let go if it sticks
    gear_release_depth_m: float | None = 0.004  # gears: let go this far below the last contact (None: push home)
    max_dmp_extra_s: float = 2.0
    # The most each finger pushes while opening: a finger opening into a neighbour stalls there with 2 x 5 N (the
    # linkage couples both fingers' motors), and a stall short of the opening's target is a contact (_open). Opening
    # at the motor's full 125 N into a neighbour built up 160 N on the wrist (tests/reproduction/test_safety.py,
    # the release case).
    open_force_n: float = 5.0
    # The fingers first close with touch_force_n per finger and the gap is checked against the part's width, then
    # squeeze with grip_force_n: a finger that meets something else first pushes it with 2 x 5 N (the linkage couples
    # both fingers' motors), not 2 x 20 N (tests/reproduction/test_safety.py, the close case).
    touch_force_n: float = 5.0
    stall_m: float = 0.002  # a finger stopped this far short of where it was sent met something
    backoff_m: float = 0.01  # the reaction's first move, away from the contact (or back along the approach axis)
    wait_clear_s: float = 5.0  # a reaction that could not relieve the contact stands still this long for it to go
    retries: int = 1  # a part knocked off by a contact and seen standing on the table is picked again this often
    # closed loop: a part stuck above its seat (it came down beside the hole or the shaft) is lifted clear, looked
    # at again in the hand with its reference, realigned and inserted again this often before it is let go
    reinsertions: int = 1
    protective_back_s: float = 0.5  # after the arm's protective stop, it goes back this long along its way
    insert: InsertConfig = field(default_factory=InsertConfig)


@dataclass
class ProcedureOutcome:
    target: str
    reference: str
    status: str = "pending"  # released | failed
    reason: str = ""
    collision: bool = False
    reaction: str = ""
    duration_s: float = 0.0
    phases_s: dict = field(default_factory=dict)
    peak_force_n: float = 0.0
    insert_status: str = ""
    slip_mm: float | None = None  # in-hand shift (plan → in-hand observation); None: not seen in the hand
    force_trace: object = None
    plan_t_s: np.ndarray | None = None  # the planned transport (DA-DMP, Eq. 21): simulated seconds …
    plan_m: np.ndarray | None = None  # … and TCP positions (K, 3) in the robot-base frame; None: no transport
    stops: list = field(default_factory=list)  # safety.Stop of every stop of the watch in this procedure
    handled: str = ""  # what a stop was and how the procedure went on ("seated; contact during release, handled")
    retried: list[str] = field(default_factory=list)  # why each retry was made
    unwatched_s: float = 0.0  # time the watch did not see (must be 0)
    unwatched_peak_n: float = 0.0  # largest |Δf| in it (must be 0)

    def summarise(self, dt: float) -> None:
        """Peak force and unwatched time from the force trace (again after the settling that follows)."""
        if self.force_trace is not None:
            self.peak_force_n = self.force_trace.peak()
            self.unwatched_s, self.unwatched_peak_n = self.force_trace.unwatched(dt)


class ProcedureFailed(Exception):
    def __init__(self, reason: str, collision: bool = False, protective: bool = False):
        super().__init__(reason)
        self.reason, self.collision, self.protective = reason, collision, protective



class Executor:
    def __init__(self, cell, observer: Observer, skill, cfg: ExecConfig | None = None, events=None):
        self.cell, self.robot, self.observer, self.skill = cell, cell.robot, observer, skill
        self.cfg = cfg or ExecConfig()
        self.spec = load_assembly()
        self.monitor = ForceMonitor(self.robot, self.cfg.collision_threshold_n, clock=lambda: cell.t_s)
        self.servo = Servo(self.robot, self.monitor)
        self.events = events  # scenario hooks: events.at(phase, executor)
        self.mounted: list[str] = []  # parts this executor has assembled (it believes)
        # where it let go of each of them: TCP (forward kinematics) ∘ the part in the hand, T_base_part
        self.placed: dict[str, np.ndarray] = {}
        self.current = -1  # index of the procedure being run
        # The clamped baseplate does not move: all its estimates of the whole case are fused (outliers left out).
        # Per procedure, covered by the parts mounted on it, clutter and the held part, its estimate slid 1.8 mm,
        # which put the CAD place of a shaft on it 2.1 mm off: the gear meant for that shaft landed on its top
        # (tests/reproduction/test_executor.py::test_the_clamped_plate_is_believed_from_all_its_views_of_the_case).
        self._plate = PoseAverager(fixed=True)
        self._avg: dict[str, PoseAverager] = {}  # this attempt's estimates of the reference and the in-hand pose
        self._avg_at: dict[str, np.ndarray] = {}  # where (TCP, m) the in-hand average began
        self._held_width: float | None = None  # the width of the part between the pads, while held
        self.belief: Belief | None = None  # what the insertion acts on, for diagnostics (set at "insert")
        self.q_home = np.asarray(self.robot.q_home, float)

    # ------------------------------------------------------------------ one procedure
    def run_procedure(self, i: int) -> ProcedureOutcome:
        """Run procedure ``i``. After a failure what the camera sees decides: seated → mounted; knocked off but
        standing on the table → picked again (up to ``retries``); else failed."""
        proc = self.skill.procedures[i]
        self.current = i
        out = ProcedureOutcome(proc.target, proc.reference)
        t0 = self.cell.t_s
        self.monitor.new_log()
        out.stops, out.force_trace = self.monitor.stops, self.monitor.trace
        for attempt in range(1 + max(0, self.cfg.retries)):
            self._avg, self._avg_at = {}, {}
            self._held_width = None
            try:
                if self.monitor.hit:
                    raise ProcedureFailed(f"the arm is stopped in contact ({self.monitor.last_delta_n:.1f} N) "
                                          "since an earlier stop: a person must clear it")
                self._run(proc, out)
                out.status, out.reason = "released", ""
                break
            except ProcedureFailed as e:
                err = e
            except ProtectiveStop as e:  # a contact on the arm's links, which the wrist does not feel
                self.monitor.protective_stop(e.force_n, e.where)
                err = ProcedureFailed(str(e), collision=True, protective=True)
            out.status, out.reason, out.collision = "failed", err.reason, out.collision or err.collision
            if err.protective:
                reaction = self._after_protective_stop()
                out.reaction = f"{out.reaction}; {reaction}" if out.reaction else reaction
            elif err.collision:
                reaction = self._react()
                out.reaction = f"{out.reaction}; {reaction}" if out.reaction else reaction
            elif not self.monitor.hit:
                reaction = self._let_go()
                if reaction:
                    out.reaction = f"{out.reaction}; {reaction}" if out.reaction else reaction
            if self.monitor.hit:
                break  # stopped in contact: nothing moves any more
            T_seen = self._in_place_after(proc)
            if T_seen is not None:
                # what the camera sees decides: the part is seated, whatever happened after it seated
                stop_phase = next((st.phase for st in out.stops if st.phase != "reaction"), "")
                out.handled = (f"seated; contact during {stop_phase}, handled" if err.collision
                               else f"seen in place after: {err.reason}")
                log.info("%s %s", proc.target, out.handled)
                out.status, out.insert_status = "released", f"{out.insert_status} (seen in place)"
                self.placed[proc.target] = T_seen
                break
            if not (err.collision and attempt < self.cfg.retries and self._graspable(proc.target)):
                break
            log.info("%s: %s; seen standing on the table: picking it again", proc.target, err.reason)
            out.retried.append(err.reason)
        out.duration_s = self.cell.t_s - t0
        out.summarise(self.robot.dt)
        if out.status == "released":
            out.reason = ""
            self.mounted.append(proc.target)
        return out

    def _run(self, proc, out: ProcedureOutcome) -> None:
        """Algorithm 2 for one procedure, phase by phase (see the module); a failure raises ProcedureFailed."""
        self.servo.sync()
        self._require_supports(proc)
        b = self._observe_scene(proc)
        self._mark(out, "grasp")
        plan = self.pick(proc, b)
        self._mark(out, "transport")
        self._look_in_hand(proc, plan, b, out)
        self._transport(proc, b, out)
        self._mark(out, "align")
        b = self._align(proc, b)
        self._mark(out, "insert")
        res = self._insert(proc, b, out)
        for _ in range(self.cfg.reinsertions if self.cfg.closed_loop else 0):
            if res.status != "stuck":
                break
            out.retried.append(f"insertion stuck {1e3 * res.depth_left_m:.1f} mm above the seat: lifted clear, "
                               "looked again, inserted again")
            log.info("%s: %s", proc.target, out.retried[-1])
            self._lift_clear(b)
            b = self._align(proc, b)
            res = self._insert(proc, b, out)
        self._mark(out, "release")
        self._release(proc, plan.release_width_m, b, res, out)

    def _mark(self, out: ProcedureOutcome, phase: str) -> None:
        out.phases_s[phase] = round(self.cell.t_s, 3)

    # ------------------------------------------------------------------ the phases of Algorithm 2
    def _require_supports(self, proc) -> None:
        """O⊥ and the parts O+ rests on (goal.supports) must be in place: assembled by this executor, or, if their
        procedure failed, seen in place now (then they count as mounted)."""
        P, R = proc.target, proc.reference
        targets = [q.target for q in self.skill.procedures]
        for S in (R, *supports(self.spec, proc)):
            if S in targets and S not in self.mounted:
                T_seen = self._seen_in_place(self.skill.procedures[targets.index(S)])
                if T_seen is None:
                    raise ProcedureFailed(f"its reference {R} was not assembled" if S == R
                                          else f"{S}, which {P} rests on, was not assembled")
                log.info("%s (failed earlier) is seen in place: going on", S)
                self.mounted.append(S)
                self.placed[S] = T_seen

    def _observe_scene(self, proc) -> Belief:
        """Observe: O+ on the table, O⊥, the plate and the mate, fused and with their priors; the goal."""
        cfg = self.cfg
        P, R = proc.target, proc.reference
        if not self.monitor.rebase("observe"):  # empty gripper
            self._check(COLLISION, "the first look")
        self._event("observe")
        mate = self.spec.parts[P].meshes_with
        labels = list(dict.fromkeys([P, R, "baseplate", *([mate] if mate else [])]))
        obs = self._observe(labels, n=cfg.observe_n)
        if (P not in obs or R not in obs) and self._clear_view():
            # the arm, hovering low where it let the last part go, hides what lies within a few centimetres of
            # below it: look again with the arm at home, above the camera's view of the work area
            # (tests/reproduction/test_executor.py::test_a_part_hidden_by_the_arm_is_looked_for_from_home)
            obs.update(self._observe([k for k in labels if k not in obs], n=cfg.observe_n))
        seen: dict[str, np.ndarray] = {}
        if "baseplate" in obs:
            self._seen_ref("baseplate", obs["baseplate"].T_base_part, seen)
        for k, o in obs.items():
            if k not in (P, "baseplate"):
                seen[k] = self._seen_ref(k, o.T_base_part, seen, fuse=False)
        if P not in obs:
            raise ProcedureFailed(f"{P} not found by the camera")
        # the part to pick stands on the table on its flat bottom: upright within table_upright_deg (a gear half
        # hidden by the person's hand was estimated 10° tilted; grasped along that axis, a fingertip went into the
        # table at 512 N; test_executor.py::test_the_part_to_pick_is_taken_upright_within_the_table_prior)
        seen[P] = self._on_table(P, self._upright(obs[P].T_base_part, self.cfg.table_upright_deg))
        if R not in seen and R in self.placed:
            # a reference this robot mounted, now mostly hidden by what went on it (a shaft under a gear): look
            # again from where it was let go; failing that, that pose is the best knowledge there is
            again = self._observe([R], hints={R: self.placed[R]}, n=cfg.observe_n)
            seen[R] = self._seen_ref(R, again[R].T_base_part if R in again else self.placed[R], seen, fuse=False)
            if R not in again:
                log.info("%s not seen: using where it was let go", R)
        if R not in seen:
            raise ProcedureFailed(f"{R} not found by the camera")
        b = Belief(P, T_base_ref=seen[R], goal=np.eye(4), seen=seen)
        b.goal = self._goal(proc, b)
        return b

    def pick(self, proc, b: Belief):
        """Grasp: plan → hover → [re-observe] → descend → close → check the finger gap → lift → tare. Returns the
        plan; ``b`` gets the grasp (T_part_tcp) and the goal turned as the grasp needs (``b.seen`` is updated in
        place if O+ moved before the grasp)."""
        plan = self._approach_pick(proc, b)
        self._grasp_and_lift(proc, plan, b.seen[proc.target])
        if plan.goal_turn_rad:
            # the only finger lines clear at the pick need the part turned at the goal (whole tooth pitches for a
            # gear): every later goal keeps that turn
            b.turn_rad = plan.goal_turn_rad
            b.goal = b.goal @ G.make_T(G.rot_z(plan.goal_turn_rad), np.zeros(3))
        if not self.monitor.rebase("transport"):  # the paper's reference: the force after the grasp
            self._check(COLLISION, "lift")
        self._held_width = plan.width_m  # the pads are on a part this wide until the release
        b.T_part_tcp_grasp = plan.T_part_tcp
        b.T_part_tcp = jaw_centred(plan.T_part_tcp) if self.cfg.jaw_centring else plan.T_part_tcp
        return plan

    def _approach_pick(self, proc, b: Belief):
        """Plan the grasp of O+ as seen and go to its hover; closed loop: look again from there, and plan again if
        it moved (a person took it). Returns the plan for ``b.seen[O+]``."""
        cfg, servo = self.cfg, self.servo
        P, R = proc.target, proc.reference
        part = self.spec.parts.get(P)
        turn_step = 2 * math.pi / part.teeth if part is not None and part.teeth else math.radians(15.0)
        hidden_ok = False  # seen from home where it was: the gripper at the pre-grasp pose hides it
        for _attempt in range(4):
            T_b_part = b.seen[P]
            T_b_goal = b.seen[R] @ b.goal
            pts = self._scene_points()
            plan = plan_grasp(P, proc.grasp_pose, T_b_part, T_b_goal,
                              mounted_near_goal(self.spec, proc, self.mounted, T_b_goal, b.seen), self.robot,
                              floor_m=surface_beside(R, b.goal, P), scene_points=pts, turn_step_rad=turn_step,
                              camera_at=self._camera_at())
            if plan.reason:
                raise ProcedureFailed(plan.reason)
            log.debug("grasp plan for %s (attempt %d): finger line turned %.0f°, TCP %.1f mm above its bottom, "
                      "%d scene points, turned at the goal by %.1f°", P, _attempt + 1,
                      math.degrees(plan.yaw_changed_rad), 1e3 * plan.T_part_tcp[2, 3], 0 if pts is None else len(pts),
                      math.degrees(plan.goal_turn_rad))
            T_hover = T_b_part @ plan.T_part_tcp
            T_hover[:3, 3] += cfg.hover_m * T_b_part[:3, 2]
            self.monitor.set_phase("open")
            self._open(plan.open_width_m, "opening before the approach")
            self._event("approach")
            self._check(servo.joint_move(T_hover, cfg.transfer_s), "approach")
            if not cfg.closed_loop:
                return plan
            # from the estimate before the approach first (the open gripper hides part of it; the detector
            # may miss it then), else detected afresh (it may have been moved)
            again = self._observe([P], hints={P: T_b_part}, n=cfg.observe_n)
            if P not in again:
                again = self._observe([P], n=cfg.observe_n)
            looked_home = False
            if P not in again:
                if hidden_ok:  # seen from home where it was: the gripper at the pre-grasp pose hides it
                    log.info("%s hidden at the pre-grasp pose: grasping at the estimate from home", P)
                    return plan
                # hidden under the gripper, or moved (a person's hand took it away while the arm came, and it
                # would be grasped where it had been): look from home, where the arm hides none of the work area
                # (the hidden case: test_executor.py::test_a_part_hidden_by_the_arm_is_looked_for_from_home)
                self._clear_view()
                again = self._observe([P], n=cfg.observe_n)
                if P not in again:
                    raise ProcedureFailed(f"{P} not found by the camera after the approach (moved?)")
                looked_home = True
            T_new = self._on_table(P, self._upright(again[P].T_base_part, cfg.table_upright_deg))
            if np.linalg.norm(T_new[:3, 3] - T_b_part[:3, 3]) >= cfg.reobserve_move_m:
                b.seen[P] = T_new  # it moved (someone took it): plan the grasp again
            elif looked_home:
                hidden_ok = True  # where it was: back to the pre-grasp pose
            else:
                return plan
        raise ProcedureFailed(f"{P} kept moving before the grasp")

    def _grasp_and_lift(self, proc, plan, T_b_part: np.ndarray) -> None:
        """From the hover: down along the part's axis (slowly for the last ``final_m``), close, check the gap, lift
        back to the hover."""
        cfg, servo = self.cfg, self.servo
        T_grasp = T_b_part @ plan.T_part_tcp
        T_hover = T_grasp.copy()
        T_hover[:3, 3] += cfg.hover_m * T_b_part[:3, 2]
        self._event("descend")
        T_near = T_grasp.copy()
        T_near[:3, 3] += cfg.final_m * T_b_part[:3, 2]
        self._check(servo.line(T_near, cfg.descend_speed_m_s, settle_s=0.0), "descent to the grasp")
        self._check(servo.line(T_grasp, cfg.final_speed_m_s), "descent to the grasp")
        held = self._close(cfg.grip_force_n, plan.width_m)
        gap = self.robot.finger_gap_m()
        if not held or abs(gap - plan.width_m) > 0.006:
            raise ProcedureFailed(f"grasp missed {proc.target} (finger gap {gap * 1e3:.1f} mm, "
                                  f"expected {plan.width_m * 1e3:.1f})")
        servo.sync()
        self._event("lift")
        T_near = servo.T_cmd.copy()
        T_near[:3, 3] += cfg.final_m * UP
        self._check(servo.line(T_near, cfg.final_speed_m_s, settle_s=0.0), "lift")
        self._check(servo.line(T_hover, cfg.descend_speed_m_s, settle_s=0.3), "lift")

    def _look_in_hand(self, proc, plan, b: Belief, out: ProcedureOutcome) -> None:
        """Closed loop: observe O+ in the hand (hint: FK · the grasp) and O⊥; T_part_tcp of Eq. (21) as measured,
        O⊥ and the goal from the fresh views. Open loop: the grasp is T_part_tcp."""
        P, R = proc.target, proc.reference
        b.T_base_tcp = self.servo.T_measured()
        if not self.cfg.closed_loop:
            return
        hint = {P: b.T_base_tcp @ G.invert(plan.T_part_tcp)}
        inhand = self._observe(list(dict.fromkeys([P, R, "baseplate"])), hints=hint, n=self.cfg.observe_n)
        if P in inhand:
            b.T_part_tcp = self._fuse("hand", self._in_hand(b.T_base_tcp, inhand[P].T_base_part, b),
                                      at=b.T_base_tcp[:3, 3])
            out.slip_mm = 1e3 * float(np.linalg.norm(b.T_part_tcp[:3, 3] - plan.T_part_tcp[:3, 3]))
        if "baseplate" in inhand:
            self._seen_ref("baseplate", inhand["baseplate"].T_base_part, b.seen)
        if R in inhand:
            b.T_base_ref = b.seen[R] = self._seen_ref(R, inhand[R].T_base_part, b.seen)
        b.goal = self._goal(proc, b)

    def _transport(self, proc, b: Belief, out: ProcedureOutcome) -> None:
        """The DA-DMP from the observed O+-in-O⊥ pose to the goal, planned (``out.plan_t_s``, ``out.plan_m``) and
        followed at the control rate through Eq. (21), held above the mounted neighbours (``b.approach_m``)."""
        self._event("transport")
        T_ref_part0 = G.invert(b.T_base_ref) @ b.T_base_tcp @ G.invert(b.T_part_tcp)
        da = proc.dmp
        da.plan(G.T_to_pq(T_ref_part0), G.T_to_pq(b.goal))
        dmp = da.dmp_
        dmp.configure(start=G.T_to_pq(T_ref_part0), goal=G.T_to_pq(b.goal))
        b.engage_m = engage_height(proc, b.goal, self.cfg.engage_margin_m)
        # the approach passes above the mounted neighbours
        b.approach_m = max(b.engage_m, clear_height(self.spec, proc, self.mounted, self.cfg.engage_margin_m))
        # ... and on its way above whatever it passes over (a mounted shaft beside the path)
        b.floor = path_floor(self.spec, proc, self.mounted, self.cfg.engage_margin_m)
        out.plan_t_s, out.plan_m = self._planned_tcp(dmp, b)
        self._follow(dmp, proc, b)

    def _planned_tcp(self, dmp, b: Belief) -> tuple[np.ndarray, np.ndarray]:
        """The transport as planned before it starts: the DMP's open-loop rollout mapped by Eq. (21) to TCP
        positions in the base frame, held above the path's floor as :meth:`_follow` holds it. Returns (simulated
        seconds, (K, 3) m); the online goal updates of the closed loop are not in it."""
        T, Y = dmp.open_loop()
        pos = np.empty((len(Y), 3))
        for k, y in enumerate(Y):
            pos[k] = b.tcp_pose(above_floor(G.pq_to_T(y), b.goal, b.floor, b.approach_m, self.cfg.floor_blend_m))[:3, 3]
        return self.cell.t_s + T, pos

    def _follow(self, dmp, proc, b0: Belief) -> None:
        """Step the DMP at the control rate; Eq. (21) maps each pose to the TCP in the frames of ``b0`` (the belief
        the transport started from, left as it is); closed loop: goal filtering online, the fresh estimates' goal
        expressed in those frames and given to the DMP (set_goal)."""
        cfg, servo, dt = self.cfg, self.servo, self.robot.dt
        tau = dmp.tau_
        g_cmd = b0.goal.copy()
        next_obs = (1.0 - cfg.final_fraction) * tau
        n_max = int((tau + cfg.max_dmp_extra_s) / dt)
        for k in range(n_max):
            t = (k + 1) * dt
            y, _ = dmp.step(dt=dt)
            lat = np.linalg.norm(y[:2] - g_cmd[:2, 3])
            # Above the reference's top until on the axis, and above what it passes over (the demo's own
            # insertion is replaced by the compliant one).
            T_ref_part = above_floor(G.pq_to_T(y), g_cmd, b0.floor, b0.approach_m, cfg.floor_blend_m)
            self._check(servo.tick(b0.tcp_pose(T_ref_part)), "transport")  # Eq. (21)
            if cfg.closed_loop and t >= next_obs and t < tau:
                next_obs = t + cfg.online_period_s
                est = self._refine(proc, b0, n=1)
                # The same end-effector pose in the frame the DMP runs in (Eq. 21 with the new estimates).
                g_cmd = (G.invert(b0.T_base_ref) @ est.T_base_ref @ est.goal @ est.T_part_tcp
                         @ G.invert(b0.T_part_tcp))
                dmp.set_goal(G.T_to_pq(g_cmd))
            if t >= tau and lat < 0.0005:
                break

    def _align(self, proc, b: Belief) -> Belief:
        """Onto the axis, ``b.approach_m`` above the seat; closed loop: once more, slowly, from fresh estimates.
        Returns the belief the insertion acts on."""
        self._event("align")
        for speed in (self.cfg.approach_speed_m_s, 0.02) if self.cfg.closed_loop else (self.cfg.approach_speed_m_s,):
            b = self._refine(proc, b)
            T_pre = b.tcp_pose(b.goal)
            T_pre[:3, 3] += b.approach_m * b.T_base_ref[:3, 2]
            self._check(self.servo.line(T_pre, speed), "alignment above the seat")
        return b

    def _refine(self, proc, b: Belief, n: int | None = None) -> Belief:
        """Closed loop: re-observe O+ (in the hand) and O⊥; returns a new Belief with the updated T_base_ref,
        T_part_tcp and goal (``b`` itself is left as it was; ``b.seen`` is updated). Open loop: ``b``."""
        if not self.cfg.closed_loop:
            return b
        P, R = proc.target, proc.reference
        b = dataclasses.replace(b, T_base_tcp=self.servo.T_measured())
        mate = self.spec.parts[P].meshes_with
        labels = list(dict.fromkeys([P, R, "baseplate"] + ([mate] if mate else [])))
        obs = self._observe(labels, hints={P: b.T_base_part}, n=n or self.cfg.observe_n)
        if "baseplate" in obs:
            self._seen_ref("baseplate", obs["baseplate"].T_base_part, b.seen)
        if R in obs:
            b.T_base_ref = b.seen[R] = self._seen_ref(R, obs[R].T_base_part, b.seen)
        for k in labels[2:]:
            if k in obs and k != "baseplate":
                b.seen[k] = self._seen_ref(k, obs[k].T_base_part, b.seen)
        if P in obs:
            b.T_part_tcp = self._fuse("hand", self._in_hand(b.T_base_tcp, obs[P].T_base_part, b),
                                      at=b.T_base_tcp[:3, 3])
        b.goal = self._goal(proc, b)
        return b

    def _insert(self, proc, b: Belief, out: ProcedureOutcome) -> InsertResult:
        """F/T-guided compliant insertion from the hover on the axis (insertion.py), with a tooth-phase search for
        a gear; a gear is let go once its bore is on the shaft and its teeth are past every mate's top."""
        cfg = self.cfg
        self.belief = b  # what it acts on (diagnostics)
        self._event("insert")
        self.monitor.set_phase("insert")
        part = self.spec.parts.get(proc.target)
        yaw_search = math.pi / part.teeth if part is not None and part.meshes_with else None
        h_contact, more = b.engage_m - cfg.engage_margin_m, contact_heights(self.spec, proc, self.mounted)
        # Pushing a gear down its last millimetres with the stiff arm gave 10-24 N contact spikes (3 of 24
        # procedures, measured); sliding down by its own weight it seats. No test pins the depth.
        release_below = (min((h_contact, *more)) - cfg.gear_release_depth_m
                         if proc.target.startswith("gear") and cfg.gear_release_depth_m is not None else None)
        res = insert(self.servo, self.monitor, b.tcp_pose(b.goal), b.T_base_ref[:3, 2], b.T_base_goal[:3, 3],
                     cfg.insert, yaw_search, contact_height_m=h_contact, more_contacts_m=more,
                     release_engaged_m=cfg.release_engaged_m, release_below_m=release_below)
        out.insert_status = res.status
        log.debug("insert: %s", res)
        if res.status == COLLISION:
            self._check(COLLISION, "insertion")
        return res

    def _lift_clear(self, b: Belief) -> None:
        """From a stuck insertion, holding the part: straight up the reference's axis until the TCP is where the
        alignment leaves it (``b.approach_m`` above the seat), clear of what it stood on."""
        servo = self.servo
        servo.sync()
        self.monitor.set_phase("align")
        axis = b.T_base_ref[:3, 2]
        h = float((servo.T_cmd[:3, 3] - b.tcp_pose(b.goal)[:3, 3]) @ axis)
        T_up = servo.T_cmd.copy()
        T_up[:3, 3] += max(0.0, b.approach_m - h) * axis
        self._check(servo.line(T_up, self.cfg.final_speed_m_s), "the lift off a stuck insertion")

    def _release(self, proc, width_m: float, b: Belief, res: InsertResult, out: ProcedureOutcome) -> None:
        """Open to ``width_m``, retreat along the axis; closed loop: a gear seen high on its seat is pressed home."""
        cfg, servo = self.cfg, self.servo
        self._event("release")
        servo.sync()
        self.placed[proc.target] = servo.T_cmd @ G.invert(b.T_part_tcp)
        self._open(width_m, "release")
        self._held_width = None
        servo.sync()
        if not self.monitor.rebase("retreat"):
            self._check(COLLISION, "release")
        T_up = servo.T_cmd.copy()
        T_up[:3, 3] += cfg.hover_m * b.T_base_ref[:3, 2]
        self._check(servo.line(T_up, cfg.descend_speed_m_s), "retreat")
        if not res.ok:
            raise ProcedureFailed(f"insertion {res.status}: {res.depth_left_m * 1e3:.1f} mm above the seat")
        part = self.spec.parts.get(proc.target)
        if cfg.closed_loop and cfg.press_check and part is not None and part.teeth:
            self._press_if_high(proc, b.T_base_goal, b.seen, out)

    def _press_if_high(self, proc, T_b_goal: np.ndarray, seen: dict, out: ProcedureOutcome) -> None:
        """A gear let go on its shaft, seen high or tilted on its seat, is pushed down by the open fingertips on
        either side of the shaft, along the finger line nearest to its lean that clears the mounted neighbours."""
        cfg, robot, servo = self.cfg, self.robot, self.servo
        P, R = proc.target, proc.reference
        a = T_b_goal[:3, 2]
        for attempt in range(cfg.press_tries):
            obs = self._observe([P], hints={P: self.placed[P]}, n=cfg.observe_n)
            if P not in obs:
                return
            rel = G.invert(T_b_goal) @ obs[P].T_base_part
            high, tilt = float(rel[2, 3]), G.axis_tilt(rel[:3, :3], np.eye(3))
            if high < cfg.press_above_m and tilt < math.radians(cfg.press_tilt_deg):
                return
            lean = rel[:2, 2]  # the second try turned by 90°
            yaw = (math.atan2(lean[1], lean[0]) if np.linalg.norm(lean) > 1e-3 else 0.0) + 0.5 * math.pi * attempt
            near = mounted_near_goal(self.spec, proc, self.mounted, T_b_goal, seen)
            mounted = {k: v for k, v in near.items() if k not in (P, R)}
            T_pt, width = plan_press(P, yaw, T_b_goal, mounted, robot)
            if T_pt is None:
                log.info("%s seen %.1f mm high, %.1f° tilted: no finger line to press it clears the neighbours",
                         P, 1e3 * high, math.degrees(tilt))
                return
            log.info("%s seen %.1f mm high, %.1f° tilted on its seat: pressing it down (try %d)", P, 1e3 * high,
                     math.degrees(tilt), attempt + 1)
            self._event("press")
            T_end = T_b_goal @ T_pt
            start = max(high, 0.0) + part_shape(P).radius_m * math.sin(tilt) + 0.008
            T_above, T_start = T_end.copy(), T_end.copy()
            T_above[:3, 3] += (start + 0.03) * a
            T_start[:3, 3] += start * a
            self._open(width, "the move to press")
            servo.sync()
            self._check(servo.line(T_above, cfg.descend_speed_m_s), "the move to press")
            self._check(servo.line(T_start, cfg.descend_speed_m_s), "the move to press")
            if not self.monitor.rebase("press"):
                self._check(COLLISION, "the move to press")
            st, h_end = press_down(servo, self.monitor, T_end, a, start, cfg.press_force_n,
                                   speed_m_s=cfg.insert.slow_speed_m_s)
            out.insert_status += f", pressed ({st}, {1e3 * h_end:+.1f} mm)"
            if st == COLLISION:
                self._check(COLLISION, "pressing the gear home")
            self.monitor.set_phase("retreat")  # no re-tare: the fingertips may still touch the gear
            self._check(servo.line(T_above, cfg.descend_speed_m_s), "the retreat after pressing")


    # ------------------------------------------------------------------ belief: priors and fusion
    def _goal(self, proc, b: Belief) -> np.ndarray:
        """T_ref_part at the end for the belief ``b`` (goal.goal_pose, with this executor's settings)."""
        return goal_pose(self.spec, proc, b.T_base_ref, b.T_base_part, b.seen, b.turn_rad,
                         snap_to_cad=self.cfg.snap_goal_to_cad, overtravel_m=self.cfg.insert.overtravel_m)

    def _on_table(self, name: str, T: np.ndarray) -> np.ndarray:
        """``T`` raised onto the table the camera sees around the part (belief.on_table)."""
        return on_table(T, part_shape(name).radius_m, self._scene_points())

    def _upright(self, T: np.ndarray, prior_deg: float | None = None) -> np.ndarray:
        return snap_upright(T, UP, math.radians(self.cfg.upright_prior_deg if prior_deg is None else prior_deg))

    def _ref_pose(self, name: str, T: np.ndarray, mounted: bool, T_b_plate: np.ndarray | None = None) -> np.ndarray:
        """A reference part's pose. A part lying on the table, or the clamped baseplate, is upright (prior).
        Where a part this robot mounted on the baseplate (pushed home by force, see insertion.py) stands is its
        hole's, not the camera's: its frame origin is at its CAD mounted place on the believed plate
        (``T_b_plate``), and it stands upright in the hole (within ``mounted_upright_deg``). Seen from above, a
        standing shaft's position along its axis read 9.8-12.5 mm high (gears meant for it, let go that far above
        their seat, wedged); its axis read 0.6-5.0° tilted, mostly towards -x, -y of the base, 1-4 mm at its top
        (gears landed on the shaft's top beside its end), while every such shaft stood upright within 0.05°
        (ground truth at 12 gear insertions on four bench layouts; with this prior the shaft's top was believed
        within 0.6 mm, and all 24 procedures of those layouts succeeded). The plate's estimate is within 0.4 mm
        (measured, same cases). Pinned by tests/reproduction/test_executor.py::
        test_a_mounted_shaft_stands_upright_at_its_place_on_the_plate and
        test_gear_onto_a_mounted_shaft_read_high_seats.
        """
        if not mounted or name == "baseplate":
            return self._upright(T)
        part = self.spec.parts.get(name)
        if T_b_plate is not None and part is not None and part.reference == "baseplate" and self._on_plate(name):
            T = self._upright(T, self.cfg.mounted_upright_deg)
            T[:3, 3] = (T_b_plate @ part.T_ref_part)[:3, 3]
        return T

    def _seen_ref(self, name: str, T: np.ndarray, seen: dict, fuse: bool = True) -> np.ndarray:
        """A reference's estimate ``T`` as believed: the baseplate fused over the case (``seen['baseplate']`` is
        updated), another part via :meth:`_ref_pose` on the believed plate, fused over the procedure if ``fuse``."""
        if name == "baseplate":
            seen["baseplate"] = self._plate.add(self._upright(T))
            return seen["baseplate"]
        T = self._ref_pose(name, T, name in self.mounted, seen.get("baseplate"))
        return self._fuse(name, T) if fuse else T

    def _on_plate(self, name: str) -> bool:
        """False if the skill mounts ``name`` somewhere other than the baseplate (its CAD reference): then the CAD
        place does not apply."""
        return not any(q.target == name and q.reference != "baseplate" for q in self.skill.procedures)

    def _fuse(self, key: str, T: np.ndarray, at: np.ndarray | None = None) -> np.ndarray:
        """Average with this procedure's earlier estimates of the same rigid pose (closed loop): the reference
        at rest and the part in the hand are observed 10-20 times per procedure; noise falls with √n.

        ``at`` (the TCP's position, m): the part in the hand is averaged only over estimates taken within
        ``in_hand_fuse_m`` of where its current average began. What the camera's calibration has wrong turns with
        the place (a residual turn of 0.3° makes two estimates taken 30 cm apart disagree by 1.5 mm), and Eq. 21
        needs the in-hand estimate of the place where O⊥ is seen with it, near the goal (pinned by
        tests/reproduction/test_executor.py::test_the_part_in_the_hand_is_averaged_only_near_where_it_was_seen)."""
        if at is not None:
            start = self._avg_at.get(key)
            if start is None or np.linalg.norm(np.asarray(at) - start) > self.cfg.in_hand_fuse_m:
                self._avg[key], self._avg_at[key] = PoseAverager(), np.asarray(at, float).copy()
        return self._avg.setdefault(key, PoseAverager()).add(T)

    def _in_hand(self, T_b_tcp: np.ndarray, T_b_part: np.ndarray, b: Belief) -> np.ndarray:
        """T_part_tcp measured in the hand (belief.in_hand_pose: upright between the pads, the grasp's depth).

        Not centred between the jaws (``jaw_centring_in_hand``): the pads centre the part in the robot's frame,
        but the camera sees it, and O⊥ beside it, in its own. Under a calibration error of δ along the closing
        axis the centred part is seen δ off; Eq. 21 composes T_part_tcp with the camera's O⊥, so the offset seen
        keeps both in one frame, where zeroing it moves the part δ off its seat (gear0 let go 7.5 mm beside its
        peg on a development case with a 2.9 mm / 0.49° calibration error). Pinned by
        tests/reproduction/test_executor.py::test_a_calibration_error_along_the_jaws_does_not_move_the_part_off_its_seat."""
        T_part_tcp = in_hand_pose(T_b_tcp, T_b_part, math.radians(self.cfg.upright_prior_deg),
                                  b.T_part_tcp_grasp if self.cfg.grasp_depth_prior else None)
        return jaw_centred(T_part_tcp) if self.cfg.jaw_centring_in_hand else T_part_tcp

    # ------------------------------------------------------------------ watched motion, gripper and observation
    def _event(self, phase: str) -> None:
        log.debug("%s: %s at sim %.2f s (wall %.1f s)", self.skill.procedures[self.current].target, phase,
                  self.cell.t_s, time.perf_counter())
        self.monitor.set_phase(phase)
        if self.events is not None:
            self.events.at(phase, self)

    def _check(self, status: str, what: str) -> None:
        if status == COLLISION:
            raise ProcedureFailed(f"collision during {what} (|Δf| = {self.monitor.last_delta_n:.1f} N "
                                  f"> {self.monitor.threshold_n:g} N)", collision=True)
        if status != OK:
            raise ProcedureFailed(f"{status} during {what}")

    def _observe(self, labels, hints=None, n: int = 1) -> dict:
        return observe_averaged(self.observer, labels, n, hints=hints,
                                step=lambda: self._check(self.servo.hold(0.02), "an observation"))

    def _open(self, width_m: float | None, what: str) -> float:
        """Open the gripper, force-limited and watched: a finger opening into something is a contact (the watch
        stops the fingers there, and the reaction backs off along the approach axis)."""
        gap = self.robot.open(width_m, force_n=self.cfg.open_force_n, stop_if=self.monitor.check)
        self._check(COLLISION if self.monitor.hit else OK, what)
        want = 2 * self.robot.spec.finger_stroke_m if width_m is None else width_m
        if gap < want - self.cfg.stall_m:
            self.monitor.declare_stop()
            raise ProcedureFailed(f"the fingers met something while opening ({1e3 * gap:.0f} mm of "
                                  f"{1e3 * want:.0f} mm) during {what}", collision=True)
        return gap

    def _close(self, force_n: float, width_m: float) -> bool:
        """Close on a part ``width_m`` wide, watched: first with ``touch_force_n``; fingers stopped wider than the
        part met something else (a contact: stop, react); then squeeze with ``force_n``."""
        self.monitor.set_phase("close")
        self.robot.close(self.cfg.touch_force_n, stop_if=self.monitor.check)
        self._check(COLLISION if self.monitor.hit else OK, "the grasp")
        gap = self.robot.finger_gap_m()
        if gap > width_m + 0.006:
            self.monitor.declare_stop()
            raise ProcedureFailed(f"the fingers met something before the part (stopped at {1e3 * gap:.0f} mm, "
                                  f"the part is {1e3 * width_m:.0f} mm)", collision=True)
        held = self.robot.close(force_n, stop_if=self.monitor.check)
        self._check(COLLISION if self.monitor.hit else OK, "the grasp")
        return held

    def _clear_view(self) -> bool:
        """Move the arm to its home pose, which the camera sees above the work area (none of the work area's
        pixels), unless it is there: False if it already was (a collision on the way fails the procedure)."""
        T_home = self.robot.fk(self.q_home)
        if np.linalg.norm(self.servo.T_cmd[:3, 3] - T_home[:3, 3]) < 0.01:
            return False
        log.info("looking again from the home pose")
        self.monitor.set_phase("home")
        T_up = self.servo.T_cmd.copy()  # straight up first, clear of what is below
        T_up[:3, 3] += max(0.0, T_home[2, 3] - T_up[2, 3]) * UP
        self.servo.sync()
        self._check(self.servo.line(T_up, 2 * self.cfg.descend_speed_m_s), "the move to look again")
        self._check(self.servo.joint_move(T_home, self.cfg.transfer_s), "the move to look again")
        return True

    def _camera_at(self) -> np.ndarray | None:
        """The camera's position in the base frame (its calibration), if the observer has one."""
        T = getattr(self.observer, "T_base_cam", None)
        return None if T is None else np.asarray(T, float)[:3, 3]

    def _scene_points(self) -> np.ndarray | None:
        """The camera's points (base frame) from the observer's last frame, if it gives them."""
        points = getattr(self.observer, "points", None)
        return points() if callable(points) else None

    # ------------------------------------------------------------------ after a stop or a failure
    def _react(self) -> str:
        """The reaction to a stop of the watch (which already stopped the arm and the fingers in the period of the
        contact): open the gripper (force-limited; not when opening is what met the obstacle), back off
        ``backoff_m`` away from the contact — along the measured push on the tool, or back along the approach
        axis where the fingers are around or on a part (``AXIAL_PHASES``) — then 5 cm up. Every move is watched:
        one that makes the contact worse stops too; a contact still there is waited out (``wait_clear_s``).
        Returns what was done."""
        cfg, mon, robot, servo = self.cfg, self.monitor, self.robot, self.servo
        phase = mon.stops[-1].phase if mon.stops else mon.phase
        push = mon.force_base()  # the environment's push on the tool at the stop, base frame
        servo.sync()
        mon.set_phase("reaction")
        done = ["stopped"]
        opening = phase in ("release", "open")
        held = self._held_width
        if opening and held is not None and robot.finger_gap_m() < held + 0.001:
            # stopped at the release with the pads still on the part (a jammed part pushing one pad): backing off
            # now would pull it out of its seat, so the pads first clear it (watched, at the opening force)
            mon.begin_reaction()
            gap = robot.open(held + 0.004, force_n=cfg.open_force_n, stop_if=mon.check)
            done.append(f"let go of the part ({1e3 * gap:.0f} mm)" if not mon.hit else
                        f"letting go stopped by a contact at {1e3 * gap:.0f} mm")
        if not opening:
            mon.begin_reaction()
            gap = robot.open(force_n=cfg.open_force_n, stop_if=mon.check)
            done.append("opened gripper" if not mon.hit else f"opening stopped by a contact at {1e3 * gap:.0f} mm")
        if phase in AXIAL_PHASES or np.linalg.norm(push) < 1.0:
            away, how = -servo.T_cmd[:3, 2], "back along the approach axis"
        else:
            away, how = push / np.linalg.norm(push), "away from the contact"
        for move, speed, label in ((cfg.backoff_m * away, 0.02, f"backed off {1e3 * cfg.backoff_m:.0f} mm {how}"),
                                   (0.05 * UP, 0.05, "retreated 5 cm up")):
            mon.begin_reaction()
            st = self._reaction_move(move, speed)
            done.append(label if st == OK else f"{label} — stopped ({st})")
            if not opening and st == OK and robot.finger_gap_m() < 2 * robot.spec.finger_stroke_m - 0.002:
                mon.begin_reaction()  # clear of what pinned the fingers: open the rest of the way
                gap = robot.open(force_n=cfg.open_force_n, stop_if=mon.check)
                done.append(f"opened gripper ({1e3 * gap:.0f} mm)" if not mon.hit else
                            f"opening stopped by a contact at {1e3 * gap:.0f} mm")
        if mon.last_delta_n > mon.threshold_n:
            # still in contact (a person still pushing, a part still pinned): stand still until it is gone, then up
            t0, k = self.cell.t_s, 0
            while mon.last_delta_n > mon.threshold_n and self.cell.t_s - t0 < cfg.wait_clear_s:
                robot.step_control()
                k += 1
            if mon.last_delta_n <= mon.threshold_n:
                mon.begin_reaction()
                if not opening:  # what held the fingers may have gone with it
                    robot.open(force_n=cfg.open_force_n, stop_if=mon.check)
                st = self._reaction_move(0.05 * UP, 0.05)
                done.append(f"waited {k * robot.dt:.1f} s for the contact to clear, "
                            f"opened to {1e3 * robot.finger_gap_m():.0f} mm, retreated 5 cm up"
                            + ("" if st == OK else f" — stopped ({st})"))
        what = ", ".join(done)
        if not mon.end_reaction(what):
            what += f"; still {mon.last_delta_n:.1f} N: the arm stays stopped"
        servo.sync()
        return what

    def _after_protective_stop(self) -> str:
        """The reaction to the arm's own protective stop (a link met something with more than the safety force limit;
        the wrist sensor may have felt nothing): wait until the controller allows the unlock (5 s on a UR) and unlock
        it, go back by the TCP's motion of the last ``protective_back_s`` before the stop (that way was clear; a part
        in the hand goes back with it), then open the gripper (force-limited). Watched as any reaction; a second
        protective stop in it leaves the arm stopped (ProtectiveStop goes up to the caller). Returns what was done
        (tests/reproduction/test_safety.py::test_a_forearm_contact_is_the_arms_protective_stop_and_the_run_goes_on).
        """
        cfg, mon, robot, servo = self.cfg, self.monitor, self.robot, self.servo
        waited = robot.unlock_protective_stop()
        done = [f"protective stop unlocked after {waited:.1f} s"]
        servo.sync()
        mon.set_phase("reaction")
        t_read, t_stop = np.asarray(mon.trace.t_s), mon.stops[-1].t_s
        k, i_stop = np.searchsorted(t_read, [t_stop - cfg.protective_back_s, t_stop])
        if k < len(t_read):
            # the last motion reversed, from where the arm stands now (a hard contact may have pushed it aside)
            tr, i_stop = mon.trace, min(int(i_stop), len(t_read) - 1)
            T_back = servo.T_cmd.copy()
            T_back[:3, 3] += np.asarray(tr.tcp_m[k]) - np.asarray(tr.tcp_m[i_stop])
            mon.begin_reaction()
            st = servo.line(T_back, 0.05)
            done.append(f"went back {cfg.protective_back_s:g} s along its way"
                        + ("" if st == OK else f" — stopped ({st})"))
        mon.begin_reaction()
        gap = robot.open(force_n=cfg.open_force_n, stop_if=mon.check)
        done.append(f"opened gripper ({1e3 * gap:.0f} mm)" if not mon.hit else
                    f"opening stopped by a contact at {1e3 * gap:.0f} mm")
        what = ", ".join(done)
        if not mon.end_reaction(what):
            what += f"; still {mon.last_delta_n:.1f} N on the wrist: the arm stays stopped"
        servo.sync()
        return what

    def _reaction_move(self, move: np.ndarray, speed_m_s: float) -> str:
        """A straight move of the TCP by ``move`` (base frame) from where the arm is; never down into the table: the
        fingertips stay 5 mm above it (the table top is z = 0 of the base)."""
        self.servo.sync()
        T = self.servo.T_cmd.copy()
        T[:3, 3] += move
        T[2, 3] = max(T[2, 3], min(self.servo.T_cmd[2, 3], self.robot.spec.fingertip_below_tcp_m + 0.005))
        return self.servo.line(T, speed_m_s)

    def _let_go(self) -> str:
        """After a failure without a contact: open and go 5 cm up, watched. Returns the reaction if that met
        something, else ''."""
        try:
            self.monitor.set_phase("let go")
            self.servo.sync()
            self._open(None, "letting go")
            self.servo.sync()
            T_up = self.servo.T_cmd.copy()
            T_up[:3, 3] += 0.05 * UP
            self._check(self.servo.line(T_up, 0.05), "the move up after letting go")
        except ProcedureFailed as e:
            return f"{e.reason}: {self._react()}" if e.collision else ""
        return ""

    def settle(self, seconds: float, out: ProcedureOutcome | None = None) -> None:
        """Hold still, watched (the settling after a release, before the next look); a contact is reacted to and
        recorded in ``out``."""
        self.monitor.set_phase("settle")
        if self.monitor.hit:
            return
        if self.servo.hold(seconds) == COLLISION:
            what = f"contact while settling: {self._react()}"
            log.info("%s", what)
            if out is not None:
                out.reaction = f"{out.reaction}; {what}" if out.reaction else what
        if out is not None:
            out.summarise(self.robot.dt)

    def _in_place_after(self, proc) -> np.ndarray | None:
        """After a failure: :meth:`_seen_in_place`, looked at from the home pose, where the arm hides none of the work
        area (after a stop it is low above the seat: the open fingers hid part of a seated gear and put it 2.4 mm
        off, tests/reproduction/test_safety.py). Perception only."""
        try:
            if not self.monitor.hit:
                self._clear_view()
            return self._seen_in_place(proc)
        except ProcedureFailed as e:
            if e.collision:
                self._react()
            return None

    def _graspable(self, name: str) -> bool:
        """The part is seen standing on the table (its bottom within 1 cm of the table top, upright within the
        table prior), where the grasp planner can pick it again."""
        try:
            obs = self._observe([name], n=self.cfg.observe_n)
        except ProcedureFailed:
            return False
        if name not in obs:
            return False
        T = obs[name].T_base_part
        upright = G.axis_tilt(T[:3, :3], np.eye(3)) < math.radians(self.cfg.table_upright_deg)
        return abs(float(T[2, 3])) < 0.01 and upright

    def _seen_in_place(self, proc) -> np.ndarray | None:
        """T_base_part of ``proc``'s O+ if the camera sees it at its goal on O⊥ (the CAD mounted pose when O⊥ is its
        CAD reference, else the learned goal): within 2 mm laterally, 3 mm along the axis (a mounted shaft's height
        reads worst) and 3° of tilt. None otherwise. Perception only."""
        P, R = proc.target, proc.reference
        obs = self._observe([P, R], hints={P: self.placed[P]} if P in self.placed else None, n=self.cfg.observe_n)
        if P not in obs or R not in obs:
            return None
        part = self.spec.parts.get(P)
        M = part.T_ref_part if part is not None and part.reference == R else np.asarray(proc.goal_pose, float)
        # the clamped plate as believed from all its views of the case (one view of it, covered by what is mounted on
        # it and by the arm, was 2-3 mm off: a seated gear0 was judged not in place, tests/reproduction/test_safety.py)
        T_b_ref = self._plate.add(self._upright(obs[R].T_base_part)) if R == "baseplate" else obs[R].T_base_part
        T = G.invert(T_b_ref) @ obs[P].T_base_part
        d = T[:3, 3] - M[:3, 3]  # in O⊥'s frame, whose +Z is the assembly axis
        ok = (np.linalg.norm(d[:2]) <= 0.002 and abs(d[2]) <= 0.003
              and G.axis_tilt(T[:3, :3], M[:3, :3]) <= math.radians(3.0))
        return obs[P].T_base_part if ok else None
