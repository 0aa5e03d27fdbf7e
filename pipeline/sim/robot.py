"""The simulated UR5 with a 2F-140-like gripper and a wrist force/torque sensor.

    >>> from pipeline.sim.cell import Cell, CellConfig
    >>> cell = Cell(CellConfig())
    >>> robot = cell.robot
    >>> T_base_tcp = robot.fk(robot.joint_positions())
    >>> q = robot.ik(T_base_tcp @ G.make_T(np.eye(3), [0, 0, 0.05]), robot.joint_positions())  # 5 cm along +Z_tcp
    >>> robot.move_joints(q, duration_s=1.0)
    >>> robot.close(force_limit_n=20.0)         # True if something is between the pads
    >>> force_n, torque_nm = robot.ft_reading()  # sensor (flange) frame
    >>> force_n = robot.wrist_force()            # the same force, fast (what the force watch polls)

Frames: ``base`` is the UR DH base frame (z up, at the bottom of the base; the arm at q = 0
points along -x), ``flange`` is DH frame 6 (also the F/T sensor frame), ``tcp`` lies between
the finger pads, ``T_flange_tcp`` a pure offset along +Z (the approach direction); the fingers
close along ±Y_tcp. Joint vectors ``q`` are (6,) radians in UR order (pan, lift, elbow, wrist 1-3).

Kinematics are the DH model (closed-form FK and the analytic UR IK of Hawkins, "Analytic
inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013): deterministic and exact,
the URDF matching it by construction (assets/robots/generate.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike

from pipeline import geometry as G
from pipeline.reproduction.hardware import ProtectiveStop
from pipeline.sim.bullet import get_base_T, set_base_T
from pipeline.sim.ft_sensor import FTSensor, FTSensorConfig
from pipeline.sim.kinematics import (
    ROBOT_DIR,
    ArmKinematics,
    RobotSpec,
    dh_fk,
    ik_flange_all,
    load_spec,
    nearest_in_limits,
)
from pipeline.sim.protective_stop import ProtectiveStopConfig, largest_link_force

__all__ = ["ROBOT_DIR", "RobotSpec", "dh_fk", "ik_flange_all", "load_spec", "nearest_in_limits", "UR5Robot",
           "RobotConfig", "MotionResult"]  # kinematics re-exported: robot API users import them from here

FT_SOURCES = ("contacts", "joint_sensor")




# --------------------------------------------------------------------------- configuration and results
@dataclass
class RobotConfig:
    """Settings of the simulated robot; the defaults are the ones the pipeline uses."""

    spec_path: Path = ROBOT_DIR / "ur5_2f140.json"
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    # Home: TCP 0.30 m above the table at (0.45, 0, 0.30) in the base frame, pointing down, elbow up.
    q_home: tuple[float, ...] = (0.2450, -1.4565, -1.5870, -1.6689, 1.5708, -1.3258)
    control_hz: float = 240.0  # joint targets per second; a divisor of the physics rate
    position_gain: float = 0.3  # PyBullet motor Kp (fraction of the position error removed per step)
    velocity_gain: float = 1.0
    # Squeeze force per finger. 20 N holds any part (≥ 18 N of friction against < 1 N of weight);
    # at 40 N PyBullet lets the pads sink ~1 mm into gear teeth and the part shifts 1.5 mm on lifting.
    grip_force_n: float = 20.0
    hold_min_gap_m: float = 0.002  # close(): pads stopped further apart than this → something is held
    ft_source: str = "contacts"  # "contacts" (exact) or "joint_sensor" (PyBullet's, biased; see ft_reading)
    # a real sensor's rate, noise, drifting zero, tool load and range on top of the contacts
    # (pipeline/sim/ft_sensor.py); None: the ideal sensor (the exact contact force, the payload's weight tared away)
    ft_model: FTSensorConfig | None = None
    # the arm's own protective stop from the force on any link (pipeline/sim/protective_stop.py); None: never stops
    protective_stop: ProtectiveStopConfig | None = field(default_factory=ProtectiveStopConfig)

    def __post_init__(self) -> None:
        self.spec_path = Path(self.spec_path)
        self.T_world_base = np.asarray(self.T_world_base, float)
        if self.T_world_base.shape != (4, 4):
            raise ValueError(f"T_world_base must be 4x4, got shape {self.T_world_base.shape}")
        if len(self.q_home) != 6:
            raise ValueError(f"q_home needs 6 joint angles, got {len(self.q_home)}")
        if self.ft_source not in FT_SOURCES:
            raise ValueError(f"ft_source {self.ft_source!r} is not one of {', '.join(FT_SOURCES)}")
        if self.control_hz <= 0:
            raise ValueError(f"control_hz must be positive, got {self.control_hz}")


@dataclass(frozen=True)
class MotionResult:
    """Outcome of a blocking motion. ``reason``: done, stopped (stop_if fired), ik_failed, ik_jump."""

    completed: bool
    reason: str
    duration_s: float
    steps: int
    max_tracking_error_rad: float = 0.0  # max over the run of |q_commanded - q_measured|
    failed_index: int | None = None  # waypoint that had no (continuous) IK solution


# --------------------------------------------------------------------------- the robot
class UR5Robot(ArmKinematics):
    """UR5 + gripper loaded into a PyBullet client, driven at a fixed control rate.

    ``step_fn(n)`` advances the world by ``n`` physics steps; the cell passes its own stepper so
    that camera hooks keep firing during blocking motions. Without one, ``p.stepSimulation`` is used.
    """

    def __init__(self, client: int, cfg: RobotConfig | None = None, step_fn: Callable[[int], None] | None = None):
        self.client = client
        self.cfg = cfg or RobotConfig()
        self.spec = load_spec(self.cfg.spec_path)
        self.body = p.loadURDF(str(self.spec.urdf), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                               physicsClientId=client)
        set_base_T(self.body, self.cfg.T_world_base, client)
        infos = [p.getJointInfo(self.body, j, physicsClientId=client)
                 for j in range(p.getNumJoints(self.body, physicsClientId=client))]
        names = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}  # a link's index is its parent joint's
        self.arm_joints = [names[n] for n in self.spec.joint_names]
        self.finger_joints = [names[n] for n in self.spec.finger_joints]
        self._solver_order: dict[tuple[int, int, int], float] = {}  # wrist_force: (link, body, link) → ±1
        self._solver_order_bodies = -1
        self.ft_joint = names[self.spec.ft_joint]  # = the index of the sensor's child link, gripper_base
        self.tcp_link = links[self.spec.tcp_link]
        self.gripper_links = [links[self.spec.flange_link], *self.finger_joints, self.tcp_link]
        # the links the protective stop watches: the arm's, not the tool's (the wrist sensor feels those)
        self._arm_links = {i: name for name, i in links.items() if i not in self.gripper_links}
        self.protective: dict | None = None  # the latched protective stop: when, where, how hard
        self.T_world_base = get_base_T(self.body, client)
        dt_phys = p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"]
        substeps = 1.0 / (dt_phys * self.cfg.control_hz)
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(f"control_hz={self.cfg.control_hz} must divide the physics rate {1 / dt_phys:g} Hz")
        self.substeps = int(round(substeps))
        self.dt = self.substeps * dt_phys  # control period, s
        self._step_fn = step_fn or self._step_physics
        for j, v in zip(self.arm_joints, self.spec.velocity):
            p.changeDynamics(self.body, j, maxJointVelocity=float(v), physicsClientId=client)  # UR speed limit
        # Both fingers of a 2F gripper are driven by one linkage: a gear constraint keeps them symmetric
        # so a grasped part is centred between the pads.
        gear = p.createConstraint(self.body, self.finger_joints[0], self.body, self.finger_joints[1], p.JOINT_GEAR,
                                  [0, 1, 0], [0, 0, 0], [0, 0, 0], physicsClientId=client)
        p.changeConstraint(gear, gearRatio=-1, erp=1.0, maxForce=1000, physicsClientId=client)  # stiff linkage
        for j in self.finger_joints:
            # Friction anchors keep a grasped part from creeping between the pads (measured, 40 N grip:
            # a 0.2 kg box slipped 2 mm and turned 5° in 3 s without them, 0.3 mm and 0.3° with).
            p.changeDynamics(self.body, j, frictionAnchor=1, physicsClientId=client)
        p.enableJointForceTorqueSensor(self.body, self.ft_joint, True, physicsClientId=client)
        self._payload: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._finger_target = self.spec.finger_stroke_m
        self._finger_force = self.cfg.grip_force_n
        # Called at the end of every control period, however the world is stepped (a motion, a wait for the
        # fingers, the cell's own stepping): the wrist sensor streams whatever the controller is doing.
        self._control_hooks: list[Callable[[], None]] = []
        self._own_steps = 0
        self.force_watch = None  # the controller's F/T watch, if one is attached (pipeline.reproduction.safety)
        self._periods = 0  # control periods ended (the sensor model's clock)
        self._ft: FTSensor | None = None
        if self.cfg.ft_model is not None:
            tool_kg = sum(p.getDynamicsInfo(self.body, k, physicsClientId=client)[0] for k in self.gripper_links)
            self._ft = FTSensor(self.cfg.ft_model, tool_kg)
            self._ft_zero = np.zeros(3)
            self._ft_v = (0, np.zeros(3), np.zeros(3))  # (period, tool velocity, acceleration) at the last reading
        self.reset_joints(np.asarray(self.cfg.q_home), finger_gap_m=2 * self.spec.finger_stroke_m)

    # ------------------------------------------------------------------ state and kinematics
    def _step_physics(self, n: int) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            self._own_steps += 1
            if self._own_steps % self.substeps == 0:
                self.end_of_period()

    def add_control_hook(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` at the end of every control period (the F/T watch: ``ForceMonitor``)."""
        self._control_hooks.append(hook)

    def remove_control_hook(self, hook: Callable[[], None]) -> None:
        if hook in self._control_hooks:
            self._control_hooks.remove(hook)

    def end_of_period(self) -> None:
        """A control period has ended: the protective stop is judged and the control hooks run (the stepper calls
        this, never a caller)."""
        self._periods += 1
        if self.cfg.protective_stop is not None and self.protective is None:
            self._judge_protective_stop(self.cfg.protective_stop)
        for hook in list(self._control_hooks):
            hook()

    def _judge_protective_stop(self, cfg: ProtectiveStopConfig) -> None:
        rows = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        force, group = largest_link_force(rows, self._arm_links)
        if force <= cfg.force_limit_n:
            return
        # held where it was one period before (a stiff arm held where the contact is goes on pressing into it, as the
        # wrist watch's stop knows too); new targets are ignored until the unlock
        q = np.clip(self.joint_positions() - self.joint_velocities() * self.dt, self.spec.lower, self.spec.upper)
        self.command_joints(q)
        self._command_fingers(0.5 * self.finger_gap_m(), self._finger_force)  # the fingers held where they are
        self.protective = {"t_s": self._periods * self.dt, "link": group, "force_n": round(force, 1), "q": q.tolist()}

    def _raise_if_stopped(self) -> None:
        st = self.protective
        if st is not None:
            raise ProtectiveStop(f"the arm's protective stop: {st['force_n']:.0f} N on the {st['link']} "
                                 f"(limit {self.cfg.protective_stop.force_limit_n:g} N)", st["force_n"], st["link"])

    def unlock_protective_stop(self) -> float:
        """Unlock a protective stop as soon as the controller allows it (``unlock_after_s`` after the stop), the arm
        held where it stopped meanwhile; then targets are taken again from where it stands. Returns the seconds
        waited (0 when not stopped)."""
        st = self.protective
        if st is None:
            return 0.0
        t0 = self._periods * self.dt
        wait = max(0, math.ceil((st["t_s"] + self.cfg.protective_stop.unlock_after_s - t0) / self.dt - 1e-9))
        self._step_fn(wait * self.substeps)
        self.protective = None
        q = self.joint_positions()
        self.command_joints(q)
        self.hold_fingers()
        return wait * self.dt

    @property
    def tool_mass_kg(self) -> float:
        """The mass below the wrist sensor whose weight and inertia its readings hold: the gripper's with a real
        sensor (``RobotConfig.ft_model``), 0 for the ideal one (contact forces only)."""
        return 0.0 if self._ft is None else self._ft.mass

    def joint_positions(self) -> np.ndarray:
        """Measured arm joint angles (6,), radians."""
        return np.array([s[0] for s in p.getJointStates(self.body, self.arm_joints, physicsClientId=self.client)])

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in p.getJointStates(self.body, self.arm_joints, physicsClientId=self.client)])

    @property
    def q_home(self) -> np.ndarray:
        """The home joints (6,): TCP 0.30 m above the table, pointing down (``RobotConfig.q_home``)."""
        return np.asarray(self.cfg.q_home, float)

    def R_base_sensor(self) -> np.ndarray:
        """The wrist F/T sensor's orientation (3, 3) in the robot base frame."""
        return self.T_world_base[:3, :3].T @ self.link_T_world(self.ft_joint)[:3, :3]

    def T_world_tcp(self) -> np.ndarray:
        """Current TCP pose in the world (4, 4)."""
        return self.T_world_base @ self.fk()

    def link_T_world(self, link: int) -> np.ndarray:
        """World pose (4, 4) of a URDF link frame as PyBullet has it (not its centre of mass)."""
        s = p.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return G.make_T(np.array(p.getMatrixFromQuaternion(s[5])).reshape(3, 3), s[4])

    def reset_joints(self, q: ArrayLike, finger_gap_m: float | None = None) -> None:
        """Teleport the arm (and fingers) to ``q`` at rest and hold it there (set-up only, not a motion)."""
        q = self._check_limits(q)
        for j, qi in zip(self.arm_joints, q):
            p.resetJointState(self.body, j, float(qi), 0.0, physicsClientId=self.client)
        if finger_gap_m is not None:
            self._finger_target = float(np.clip(finger_gap_m / 2, 0.0, self.spec.finger_stroke_m))
            for j in self.finger_joints:
                p.resetJointState(self.body, j, self._finger_target, 0.0, physicsClientId=self.client)
        self.command_joints(q)
        self._command_fingers(self._finger_target, self.cfg.grip_force_n)

    def _check_limits(self, q: ArrayLike) -> np.ndarray:
        q = np.asarray(q, float)
        if q.shape != (6,):
            raise ValueError(f"expected 6 joint angles, got shape {q.shape}")
        if np.any(q < self.spec.lower - 1e-9) or np.any(q > self.spec.upper + 1e-9):
            raise ValueError(f"joint target {np.round(q, 4).tolist()} outside the limits "
                             f"[{self.spec.lower.tolist()}, {self.spec.upper.tolist()}]")
        return q

    # ------------------------------------------------------------------ arm motion
    def command_joints(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Set the joint position targets (6,) (and feed-forward velocities) for the next control period (ignored
        while the arm is in its protective stop)."""
        if self.protective is not None:
            return
        qd = np.zeros(6) if qd is None else np.asarray(qd, float)
        p.setJointMotorControlArray(
            self.body, self.arm_joints, p.POSITION_CONTROL, targetPositions=np.asarray(q, float).tolist(),
            targetVelocities=qd.tolist(), forces=self.spec.effort.tolist(),
            positionGains=[self.cfg.position_gain] * 6, velocityGains=[self.cfg.velocity_gain] * 6,
            physicsClientId=self.client)

    def step_control(self, n: int = 1) -> None:
        """Advance the world by ``n`` control periods (``n * substeps`` physics steps); in the arm's protective stop
        (before or after them) :class:`ProtectiveStop` is raised, as a real controller's stop ends the motion."""
        self._raise_if_stopped()
        self._step_fn(n * self.substeps)
        self._raise_if_stopped()

    def _run(self, q_cmd: np.ndarray, qd_cmd: np.ndarray, stop_if: Callable[[], bool] | None) -> MotionResult:
        """Stream joint targets (n, 6) one per control period."""
        err = 0.0
        for k in range(len(q_cmd)):
            self.command_joints(q_cmd[k], qd_cmd[k])
            self.step_control()
            err = max(err, float(np.max(np.abs(q_cmd[k] - self.joint_positions()))))
            if stop_if is not None and stop_if():
                self.command_joints(self.joint_positions())  # stop where we are
                return MotionResult(False, "stopped", (k + 1) * self.dt, k + 1, err)
        return MotionResult(True, "done", len(q_cmd) * self.dt, len(q_cmd), err)

    def move_joints(self, q_target: ArrayLike, duration_s: float | None = None,
                    stop_if: Callable[[], bool] | None = None) -> MotionResult:
        """Minimum-jerk joint motion to ``q_target`` (6,), blocking.

        The duration is stretched where needed so that no joint exceeds its velocity limit (the
        peak speed of a minimum-jerk profile is 1.875 Δq / T). ``stop_if()`` is polled every
        control period; when it returns True the arm halts and the result says "stopped".
        """
        q1 = self._check_limits(q_target)
        q0 = self.joint_positions()
        dq = q1 - q0
        t_min = 1.875 * float(np.max(np.abs(dq) / self.spec.velocity))
        n = max(1, math.ceil(max(duration_s or 0.0, t_min) / self.dt - 1e-9))
        tau = np.arange(1, n + 1) / n
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / (n * self.dt)
        return self._run(q0 + s[:, None] * dq, ds[:, None] * dq, stop_if)

    def move_to_pose(self, T_base_tcp: ArrayLike, duration_s: float | None = None,
                     stop_if: Callable[[], bool] | None = None) -> MotionResult:
        """Joint-space motion to a TCP pose (IK nearest the current joints)."""
        q = self.ik(T_base_tcp)
        if q is None:
            return MotionResult(False, "ik_failed", 0.0, 0, failed_index=0)
        return self.move_joints(q, duration_s, stop_if)

    def track_cartesian(self, T_list: Sequence[np.ndarray] | np.ndarray, dt: float,
                        stop_if: Callable[[], bool] | None = None, max_jump_rad: float = 0.5) -> MotionResult:
        """Follow TCP waypoints ``T_list`` (n, 4, 4) T_base_tcp spaced ``dt`` seconds, blocking.

        Every waypoint is solved first (IK seeded by the previous solution); nothing moves if one
        has no solution or would need a jump of more than ``max_jump_rad`` in a joint (a branch
        change, or a path that starts far from the current pose: go there with :meth:`move_to_pose`
        first). Segments are interpolated linearly in joint space at the control rate and slowed
        down where a joint would exceed its velocity limit; the first runs from the measured joints.
        """
        T_list = np.asarray(T_list, float).reshape(-1, 4, 4)
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        q_way = [self.joint_positions()]
        for i, T in enumerate(T_list):
            q = self.ik(T, q_way[-1])
            if q is None:
                return MotionResult(False, "ik_failed", 0.0, 0, failed_index=i)
            if np.max(np.abs(q - q_way[-1])) > max_jump_rad:
                return MotionResult(False, "ik_jump", 0.0, 0, failed_index=i)
            q_way.append(q)
        Q = np.asarray(q_way)
        seg = np.maximum(dt, np.max(np.abs(np.diff(Q, axis=0)) / self.spec.velocity, axis=1))
        t_way = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(1, math.ceil(t_way[-1] / self.dt - 1e-9))
        t = np.minimum(np.arange(1, n + 1) * self.dt, t_way[-1])
        q_cmd = np.stack([np.interp(t, t_way, Q[:, j]) for j in range(6)], axis=1)
        idx = np.clip(np.searchsorted(t_way, t, side="left") - 1, 0, len(seg) - 1)
        qd_cmd = (np.diff(Q, axis=0) / seg[:, None])[idx]
        qd_cmd[-1] = 0.0
        return self._run(q_cmd, qd_cmd, stop_if)

    # ------------------------------------------------------------------ gripper
    def _command_fingers(self, target_m: float, force_n: float) -> None:
        if self.protective is not None:
            return  # the gripper waits for the unlock too
        for j in self.finger_joints:
            p.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=target_m, force=force_n,
                                    maxVelocity=self.spec.finger_velocity_m_s, positionGain=0.3,
                                    physicsClientId=self.client)

    def finger_gap_m(self) -> float:
        """Distance between the pads' inner faces, metres (0 closed … 0.14 open)."""
        return float(sum(s[0] for s in p.getJointStates(self.body, self.finger_joints, physicsClientId=self.client)))

    def _wait_fingers(self, timeout_s: float, done: Callable[[], bool],
                      stop_if: Callable[[], bool] | None = None) -> bool:
        """Step until ``done()``, the fingers stop (blocked), or ``stop_if()``; False if stop_if ended it (the
        fingers are then held where they are)."""
        still = 0
        for k in range(max(1, math.ceil(timeout_s / self.dt))):
            self.step_control()
            if stop_if is not None and stop_if():
                self.hold_fingers()
                return False
            v = max(abs(s[1]) for s in p.getJointStates(self.body, self.finger_joints, physicsClientId=self.client))
            still = still + 1 if v < 1e-3 and k >= 3 else 0  # stopped for 20 ms: blocked by a part
            if done() or still >= max(3, round(0.02 / self.dt)):
                return True
        return True

    def hold_fingers(self) -> None:
        """Stop the fingers where they are (each one's measured position becomes its target, same force)."""
        gap = self.finger_gap_m()
        self._finger_target = 0.5 * gap
        self._command_fingers(self._finger_target, self._finger_force)

    def open(self, width_m: float | None = None, timeout_s: float = 1.5, force_n: float | None = None,
             stop_if: Callable[[], bool] | None = None) -> float:
        """Open to ``width_m`` (default: fully, 140 mm), blocking; returns the reached gap.

        ``force_n``: the most each finger pushes while opening (default: the grip force, as a 2F gripper's one
        force setting limits both directions); a finger opening into something stalls at that force.
        ``stop_if()`` is polled every control period: when it returns True the fingers stop where they are."""
        target = self.spec.finger_stroke_m if width_m is None else float(np.clip(width_m / 2, 0,
                                                                                 self.spec.finger_stroke_m))
        force = self.cfg.grip_force_n if force_n is None else float(force_n)
        if not 0 < force <= self.spec.finger_effort_n:
            raise ValueError(f"force_n must be in (0, {self.spec.finger_effort_n}] N, got {force}")
        self._finger_target, self._finger_force = target, force
        self._command_fingers(target, force)
        self._wait_fingers(timeout_s, lambda: abs(self.finger_gap_m() - 2 * target) < 5e-4, stop_if)
        if self.finger_gap_m() < 2 * target - 0.002:
            self.hold_fingers()  # stalled against something: hold there instead of pushing on (as a 2F reports it)
        return self.finger_gap_m()

    def close(self, force_limit_n: float | None = None, timeout_s: float = 1.5,
              stop_if: Callable[[], bool] | None = None) -> bool:
        """Close with a squeeze force per finger of ``force_limit_n`` (N), blocking until the fingers stop.

        Returns True if something is held: the pads stopped more than ``hold_min_gap_m`` apart.
        The force stays applied (the motor keeps pushing towards closed) until :meth:`open`.
        ``stop_if()`` is polled every control period: when it returns True the fingers stop where they are
        and False is returned.
        """
        force = self.cfg.grip_force_n if force_limit_n is None else float(force_limit_n)
        if not 0 < force <= self.spec.finger_effort_n:
            raise ValueError(f"force_limit_n must be in (0, {self.spec.finger_effort_n}] N, got {force}")
        self._finger_target, self._finger_force = 0.0, force
        self._command_fingers(0.0, force)
        if not self._wait_fingers(timeout_s, lambda: self.finger_gap_m() < 1e-4, stop_if):
            return False
        for _ in range(max(1, round(0.05 / self.dt))):  # let the pads' contact settle (impact overshoot)
            self.step_control()
            if stop_if is not None and stop_if():
                self.hold_fingers()
                return False
        return self.finger_gap_m() > self.cfg.hold_min_gap_m

    # ------------------------------------------------------------------ wrist force/torque sensor
    def _external_wrench_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """Sum of contact forces on the gripper links: force (3,) and torque about the sensor origin (3,), world."""
        o = self.link_T_world(self.ft_joint)[:3, 3]
        f_sum, t_sum = np.zeros(3), np.zeros(3)
        links = set(self.gripper_links)
        # Unfiltered query on purpose: PyBullet flips the normal but not the friction directions when
        # a filter swaps A and B, so only the solver's own order is consistent. In it, the force on
        # A is fn·n + f1·d1 + f2·d2 (n on B, towards A); checked with a box held still on an incline.
        touching = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        if not any(c[3] in links for c in touching):
            return f_sum, t_sum  # the common case, and the unfiltered query below costs ~1 µs per contact
        for c in p.getContactPoints(physicsClientId=self.client):
            if c[1] == self.body and c[3] in links:
                sign, at = 1.0, c[5]
            elif c[2] == self.body and c[4] in links:
                sign, at = -1.0, c[6]
            else:
                continue
            f = sign * (c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13]))
            f_sum += f
            t_sum += np.cross(np.asarray(at) - o, f)
        return f_sum, t_sum

    def _external_wrench_joint_sensor(self) -> tuple[np.ndarray, np.ndarray]:
        """PyBullet's fixed-joint reaction minus the gripper's weight (model from the URDF), world frame."""
        T_w_s = self.link_T_world(self.ft_joint)
        raw = np.asarray(p.getJointState(self.body, self.ft_joint, physicsClientId=self.client)[2])
        R, o = T_w_s[:3, :3], T_w_s[:3, 3]
        weight, t_weight = np.zeros(3), np.zeros(3)
        for link in self.gripper_links:
            m = p.getDynamicsInfo(self.body, link, physicsClientId=self.client)[0]
            com = np.asarray(p.getLinkState(self.body, link, physicsClientId=self.client)[0])
            weight += m * G.GRAVITY
            t_weight += np.cross(com - o, m * G.GRAVITY)
        # Measured: the reaction is the parent's push on the child in the child frame, torque about
        # the child's centre of mass (gripper_base's, here).
        com_s = np.asarray(p.getLinkState(self.body, self.ft_joint, physicsClientId=self.client)[0])
        f = -R @ raw[:3] - weight
        t = -R @ raw[3:] + np.cross(com_s - o, -R @ raw[:3]) - t_weight
        return f, t

    def _wrench_sensor(self) -> tuple[np.ndarray, np.ndarray]:
        """External wrench on the gripper in the sensor frame (before payload compensation)."""
        f_w, t_w = (self._external_wrench_contacts() if self.cfg.ft_source == "contacts"
                    else self._external_wrench_joint_sensor())
        R = self.link_T_world(self.ft_joint)[:3, :3]
        return R.T @ f_w, R.T @ t_w

    def ft_reading(self) -> tuple[np.ndarray, np.ndarray]:
        """Wrist wrench: force (3,) N and torque (3,) N·m in the sensor (= flange) frame.

        It is the wrench the environment exerts on the tool, torque about the sensor origin, with
        the gripper's own weight removed and, after :meth:`tare`, the payload's weight too (so a
        hanging payload reads +m·g along world down; pressing the tool down onto the table reads
        a negative F_z, Z_sensor being the approach direction). Inertial forces during
        accelerations are not compensated: read it at rest or in slow motion.

        ``ft_source="contacts"`` sums the contact forces on the gripper links: exact in statics.
        ``"joint_sensor"`` uses PyBullet's fixed-joint force/torque sensor, which in PyBullet
        3.2.7 is biased by up to ~0.4 N when gravity acts along the finger axis (the finger motors
        leak into the reaction) and whose torque is unreliable; it is kept for comparison.
        """
        f, t = self._wrench_sensor()
        if self._payload is not None:
            f_world, lever, t_off = self._payload
            R = self.link_T_world(self.ft_joint)[:3, :3]
            f_pay = R.T @ f_world
            f, t = f - f_pay, t - np.cross(lever, f_pay) - t_off
        return f, t

    def wrist_force(self) -> np.ndarray:
        """The wrist sensor's force (3,) N in the sensor frame, payload tared: :meth:`ft_reading`'s force, fast.

        This is the reading a force watch polls every control period (``pipeline.reproduction.safety``); a real
        UR5 backend gives its own sensor's force here. With ``ft_source="contacts"`` it is the force of
        :meth:`_external_wrench_contacts` from the robot's own contacts only, vectorised and without the torque
        (the per-contact ``np.cross`` there costs ~1 ms a call, a third of an execution's time at the control rate).
        Equal to ft_reading's force within 1e-9 N at every control period of a procedure
        (tests/reproduction/test_executor.py::test_the_watched_force_is_the_sensor_reading_at_every_period)."""
        if self.cfg.ft_source != "contacts":
            return self.ft_reading()[0]
        links = set(self.gripper_links)
        body, client = self.body, self.client
        f = np.zeros(3)
        # The query filtered on the robot lists only its own contacts (a few, where the unfiltered one lists every
        # resting stack's hundreds, ~2 ms a period), but puts the robot first in each: where the solver has it
        # second, the normal is flipped and the friction directions are not. Which of the two a pair of
        # colliders is in the solver is fixed while both exist (Bullet orders a pair by its broadphase proxies),
        # so it is looked up once per pair in the unfiltered list and kept until a body is added or removed.
        rows = [c for c in p.getContactPoints(bodyA=body, physicsClientId=client) if c[3] in links]
        if rows:
            n_bodies = p.getNumBodies(physicsClientId=client)
            if n_bodies != self._solver_order_bodies:
                self._solver_order, self._solver_order_bodies = {}, n_bodies
            order = self._solver_order
            if any((c[3], c[2], c[4]) not in order for c in rows):
                for c in p.getContactPoints(physicsClientId=client):
                    if c[1] == body:
                        order[(c[3], c[2], c[4])] = 1.0
                    elif c[2] == body:
                        order[(c[4], c[1], c[3])] = -1.0
            # robot first in the solver: fn·n + f1·d1 + f2·d2 as listed; second: the listed n is already the
            # robot's, the friction directions are the other body's (−)
            a = np.asarray([(order.get((c[3], c[2], c[4]), 1.0), *c[7], c[9], c[10], *c[11], c[12], *c[13])
                            for c in rows])
            fn, f1, f2 = a[:, 4:5] * a[:, 1:4], a[:, 5:6] * a[:, 6:9], a[:, 9:10] * a[:, 10:13]
            f = (fn + a[:, :1] * (f1 + f2)).sum(axis=0)
        R = self.link_T_world(self.ft_joint)[:3, :3]
        if self._ft is not None:
            return self._ft_raw(f, R) - self._ft_zero
        if self._payload is not None:  # the tare (a weight turning with the gripper)
            f = f - self._payload[0]
        return R.T @ f

    def _ft_raw(self, f_contacts_world: np.ndarray, R_world_sensor: np.ndarray) -> np.ndarray:
        """The modelled sensor's reading now: the tool's acceleration from its velocity one period ago."""
        k, v_last, a = self._ft_v
        v = np.asarray(p.getLinkState(self.body, self.ft_joint, computeLinkVelocity=1,
                                      physicsClientId=self.client)[6])
        if self._periods > k:
            a = (v - v_last) / ((self._periods - k) * self.dt)
            self._ft_v = (self._periods, v, a)
        return self._ft.read(self._periods * self.dt, f_contacts_world, R_world_sensor, a)

    def tare(self) -> None:
        """Zero the sensor on the present load, modelled as a weight that turns with the gripper.

        The load is a constant world force (its weight) acting at a point fixed in the sensor
        frame. One reading fixes that point's line of action only; the point is taken on it
        nearest the TCP (a grasped part's centre of mass lies near the TCP), what the point does
        not explain of the torque is kept as a constant offset. Call it at rest, empty or after a
        grasp; it is exact for the orientation it was taken in.
        """
        if self._ft is not None:  # a real sensor's zero: whatever it reads now becomes 0
            self._ft_zero = np.zeros(3)
            self._ft_zero = self.wrist_force()
            return
        f, t = self._wrench_sensor()
        R = self.link_T_world(self.ft_joint)[:3, :3]
        nf2 = float(f @ f)
        lever = np.zeros(3)
        if nf2 > 1e-6:
            lever = np.cross(f, t) / nf2  # the part normal to f: t = lever × f
            u = f / math.sqrt(nf2)
            lever = lever + ((self.spec.T_flange_tcp[:3, 3] - lever) @ u) * u
        self._payload = (R @ f, lever, t - np.cross(lever, f))

    def clear_tare(self) -> None:
        self._payload = None
