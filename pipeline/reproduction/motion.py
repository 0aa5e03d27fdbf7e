"""Cartesian servoing of the UR5 at the control rate: IK per step, joint velocity limits, F/T watch.

    >>> servo = Servo(robot, monitor)
    >>> servo.line(T_base_tcp_goal, speed_m_s=0.1)       # straight line, minimum-jerk timing
    >>> status = servo.tick(T_base_tcp)                  # one control period towards a pose

Every control period the commanded TCP pose is solved by the analytic IK nearest the last command
(the arm keeps its configuration), the joint step is limited to ``velocity_fraction`` of each joint's
velocity limit, and the arm is stepped. The wrist force watch (:class:`ForceMonitor`) reads every control
period by itself and stops the arm on a contact; a motion polls its latch before and after each period and
returns ``collision`` (it never commands past a stop). A step whose pose has no IK solution, or would need a
jump (a branch change), is refused: the arm holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.reproduction.safety import ForceMonitor

OK, COLLISION, IK_FAILED = "ok", "collision", "ik_failed"


@dataclass
class ServoConfig:
    velocity_fraction: float = 0.8  # of each joint's velocity limit
    max_jump_rad: float = 0.5  # an IK solution further than this from the last command is a branch change
    rot_speed_rad_s: float = 1.0  # default angular speed of line()


class Servo:
    def __init__(self, robot, monitor: ForceMonitor, cfg: ServoConfig | None = None):
        self.robot = robot
        self.monitor = monitor
        self.cfg = cfg or ServoConfig()
        self.sync()

    def sync(self) -> None:
        """Take the measured joints as the command (after a motion done elsewhere)."""
        self.q_cmd = self.robot.joint_positions()
        self.T_cmd = self.robot.fk(self.q_cmd)
        self.goal = self.T_cmd  # where the motion in progress ends (T_base_tcp)

    def T_measured(self) -> np.ndarray:
        return self.robot.fk()

    def tick(self, T_base_tcp: np.ndarray | None = None) -> str:
        """One control period towards ``T_base_tcp`` (None: hold). Returns ok, collision or ik_failed."""
        if self.monitor.hit:
            return COLLISION
        status = OK
        if T_base_tcp is not None:
            q = self.robot.ik(T_base_tcp, self.q_cmd)
            if q is None or np.max(np.abs(q - self.q_cmd)) > self.cfg.max_jump_rad:
                status = IK_FAILED
            else:
                dq_max = self.cfg.velocity_fraction * self.robot.spec.velocity * self.robot.dt
                self.q_cmd = self.q_cmd + np.clip(q - self.q_cmd, -dq_max, dq_max)
                self.T_cmd = np.asarray(T_base_tcp, float)
        self.robot.command_joints(self.q_cmd)
        self.robot.step_control()
        return COLLISION if self.monitor.hit else status

    def hold(self, duration_s: float) -> str:
        for _ in range(max(1, int(round(duration_s / self.robot.dt)))):
            st = self.tick(None)
            if st != OK:
                return st
        return OK

    def line(self, T_goal: np.ndarray, speed_m_s: float = 0.1, duration_s: float | None = None,
             settle_s: float = 0.1) -> str:
        """Straight line (position) + slerp (orientation) from the last command to ``T_goal``, min-jerk timing."""
        T0 = self.T_cmd.copy()
        T_goal = np.asarray(T_goal, float)
        self.goal = T_goal
        dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
        ang = float(G.rotation_distance(T0[:3, :3], T_goal[:3, :3]))
        # A minimum-jerk profile peaks at 1.875× the mean speed.
        t = max(1.875 * dist / speed_m_s, 1.875 * ang / self.cfg.rot_speed_rad_s, 0.05)
        if duration_s is not None:
            t = max(t, duration_s)
        n = max(1, math.ceil(t / self.robot.dt))
        q0, q1 = G.R_to_quat(T0[:3, :3]), G.R_to_quat(T_goal[:3, :3])
        tau = np.arange(1, n + 1) / n
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        Rs = G.quat_to_R(G.slerp(q0, q1, s))
        for k in range(n):
            T = G.make_T(Rs[k], (1 - s[k]) * T0[:3, 3] + s[k] * T_goal[:3, 3])
            st = self.tick(T)
            if st != OK:
                return st
        return self.hold(settle_s) if settle_s > 0 else OK

    def joint_move(self, T_goal: np.ndarray, duration_s: float | None = None) -> str:
        """Joint-space minimum-jerk motion to a pose (for long transfers high above the table)."""
        if self.monitor.hit:
            return COLLISION
        self.goal = np.asarray(T_goal, float)
        q1 = self.robot.ik(T_goal, self.q_cmd)
        if q1 is None:
            return IK_FAILED
        q0 = self.q_cmd.copy()
        dq = q1 - q0
        t = max(duration_s or 0.0, 1.875 * float(np.max(np.abs(dq) / (self.cfg.velocity_fraction
                                                                      * self.robot.spec.velocity))), 0.05)
        n = max(1, math.ceil(t / self.robot.dt))
        tau = np.arange(1, n + 1) / n
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        for k in range(n):
            self.q_cmd = q0 + s[k] * dq
            self.robot.command_joints(self.q_cmd)
            self.robot.step_control()
            if self.monitor.hit:
                self.sync()
                return COLLISION
        self.T_cmd = self.robot.fk(self.q_cmd)
        return OK
