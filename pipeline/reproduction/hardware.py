"""The hardware boundary: what execution needs from a robot, a gripper, a camera and the cell that holds them.

    executor ──► Cell.robot : Robot & Gripper     joints, kinematics, one control period at a time, wrist force
             ──► Cell.render() : Camera            one RGB-D frame (colour, depth in metres)
             ──► Cell.t_s                          the cell's clock (simulated or wall), seconds

Two implementations: the simulated cell (``pipeline.sim.cell.Cell`` with ``pipeline.sim.robot.UR5Robot``) and
the real one (``pipeline.reproduction.ur``: a UR5 over ur_rtde, a Robotiq 2F-140 over its socket, an RGB-D camera
through pyrealsense2; ``execute --robot ur:HOST``). The executor (``executor.py``, ``motion.py``, ``safety.py``,
``insertion.py``) uses nothing else of either, which ``tests/reproduction/test_hardware.py`` checks against both.

Control model: the executor streams one joint target per control period (``command_joints``) and then lets
the period pass (``step_control``): the simulator steps its physics, a real arm waits for its controller's
next tick (servoJ at 125 Hz on a CB3, 500 Hz on an e-Series). At the end of every period the robot calls its
control hooks (the force watch of ``safety.py`` is one), so the wrist sensor is read every period whatever is
moving. A real arm's own protective stop is raised as :class:`ProtectiveStop` from ``step_control``.

Pose conventions: the executor's poses are 4×4 homogeneous matrices in metres (``pipeline.geometry``); a UR
controller's are ``p[x, y, z, rx, ry, rz]`` with the rotation as an axis-angle vector (rad):
:func:`matrix_from_ur_pose` and :func:`ur_pose_from_matrix` convert between them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from pipeline import geometry as G


class ProtectiveStop(RuntimeError):
    """The arm's own safety system stopped it (a real UR's protective stop, from joint torques: a contact
    anywhere on the arm). Nothing moves until it is unlocked (``Robot.unlock_protective_stop``, which a UR allows
    5 s after the stop) or a person clears it on the teach pendant. ``force_n`` and ``where``: what the arm met,
    where the controller tells (the simulated arm does; a real UR's RTDE does not)."""

    def __init__(self, message: str, force_n: float | None = None, where: str = ""):
        super().__init__(message)
        self.force_n, self.where = force_n, where


@runtime_checkable
class Robot(Protocol):
    """An arm driven one control period at a time (see the module docstring)."""

    dt: float  # control period, s
    spec: object  # kinematic data: RobotSpec (velocity, finger_stroke_m, fingertip_below_tcp_m, T_flange_tcp, …)

    @property
    def q_home(self) -> np.ndarray: ...  # (6,) rad: TCP above the work area, pointing down

    def joint_positions(self) -> np.ndarray: ...  # measured joints (6,), rad

    def fk(self, q: ArrayLike | None = None) -> np.ndarray: ...  # T_base_tcp for q (default: measured)

    def ik(self, T_base_tcp: ArrayLike, q_seed: ArrayLike | None = None) -> np.ndarray | None: ...

    def command_joints(self, q: ArrayLike, qd: ArrayLike | None = None) -> None: ...  # target for the next period

    def step_control(self, n: int = 1) -> None: ...  # let n control periods pass (hooks run at the end of each)

    def add_control_hook(self, hook: Callable[[], None]) -> None: ...

    def remove_control_hook(self, hook: Callable[[], None]) -> None: ...

    def wrist_force(self) -> np.ndarray: ...  # (3,) N in the sensor frame, payload tared

    def R_base_sensor(self) -> np.ndarray: ...  # (3, 3) the F/T sensor's orientation in the base frame

    def tare(self) -> None: ...  # zero the sensor on the present load (at rest)

    def unlock_protective_stop(self) -> float: ...  # after a ProtectiveStop: wait until allowed, unlock; seconds waited


@runtime_checkable
class Gripper(Protocol):
    """A parallel gripper: blocking moves that keep the control periods (and so the force watch) running."""

    def open(self, width_m: float | None = None, timeout_s: float = 1.5, force_n: float | None = None,
             stop_if: Callable[[], bool] | None = None) -> float: ...  # the reached gap, m

    def close(self, force_limit_n: float | None = None, timeout_s: float = 1.5,
              stop_if: Callable[[], bool] | None = None) -> bool: ...  # True: something is held

    def finger_gap_m(self) -> float: ...  # distance between the pads' inner faces, m

    def hold_fingers(self) -> None: ...  # stop the fingers where they are


@runtime_checkable
class Camera(Protocol):
    """A static RGB-D camera: ``render()`` → an object with ``rgb`` (H, W, 3) uint8 and ``depth_m`` (H, W)
    float32 (0 = no return); ``camera_json()`` → DESIGN.md's camera.json (intrinsics, T_base_cam, fps)."""

    def render(self): ...

    def camera_json(self) -> dict: ...


@runtime_checkable
class ExecutionCell(Protocol):
    """What the executor holds: the robot (an arm with its gripper), the camera's frames and the clock."""

    robot: object  # Robot & Gripper

    @property
    def t_s(self) -> float: ...

    def render(self): ...

    def camera_json(self) -> dict: ...

    def close(self) -> None: ...


def matrix_from_ur_pose(pose: Sequence[float]) -> np.ndarray:
    """4×4 pose of a UR ``p[x, y, z, rx, ry, rz]`` (m, axis-angle rad)."""
    pose = np.asarray(pose, float)
    if pose.shape != (6,):
        raise ValueError(f"a UR pose has 6 numbers, got shape {pose.shape}")
    return G.make_T(Rotation.from_rotvec(pose[3:]).as_matrix(), pose[:3])


def ur_pose_from_matrix(T: ArrayLike) -> list[float]:
    """``[x, y, z, rx, ry, rz]`` of a 4×4 pose, the rotation vector with angle in [0, π] (as the controller
    reports it)."""
    T = np.asarray(T, float)
    return [*map(float, T[:3, 3]), *map(float, Rotation.from_matrix(T[:3, :3]).as_rotvec())]
