"""A real cell behind the hardware boundary (``hardware.py``): a UR5 over ur_rtde, a Robotiq 2F-140 over its
URCap socket, an RGB-D camera through pyrealsense2. ``execute SKILL --robot ur:HOST --camera-json FILE``.

    URRobot        Robot + Gripper: our kinematics (the same DH model and IK as the simulated arm), one
                   servoJ target per control period (125 Hz on a CB3, 500 Hz on an e-Series) kept to the
                   controller's clock with initPeriod/waitPeriod, the wrist force from getActualTCPForce or an
                   FT-300 stream, the controller's protective stop raised as ProtectiveStop
    RobotiqSocket  the 2F gripper's ASCII protocol on port 63352 (SET POS/SPE/FOR/GTO, GET POS/OBJ/PRE)
    FT300Stream    a Robotiq FT-300's data stream on port 63351 ("(Fx , Fy , Fz , Mx , My , Mz)" lines)
    RealSenseCamera  colour + depth aligned to colour, depth in metres
    URCell         the three and a wall clock: what the executor holds

ur_rtde and pyrealsense2 are an optional extra (``pip install ur_rtde pyrealsense2``), imported only when a
real cell is built; every class takes its interfaces as arguments, so tests drive them with recording fakes
(tests/reproduction/test_hardware.py). Nothing here has run against hardware yet: the command sequence,
rate keeping, conversions and the gripper protocol are tested against fakes that follow the libraries'
documented behaviour.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.reproduction.hardware import ProtectiveStop, matrix_from_ur_pose, ur_pose_from_matrix
from pipeline.sim.kinematics import ROBOT_DIR, ArmKinematics, load_spec

DEFAULT_Q_HOME = (0.2450, -1.4565, -1.5870, -1.6689, 1.5708, -1.3258)  # as the simulated arm's RobotConfig


@dataclass
class URConfig:
    """Settings of a real UR5 cell. Defaults: a CB3 controller (RTDE at 125 Hz) with a Robotiq 2F-140."""

    host: str
    frequency_hz: float = 125.0  # RTDE and servo rate: 125 on a CB3, 500 on an e-Series
    servo_lookahead_s: float = 0.1  # servoJ lookahead time (0.03–0.2 s): smooths the target, adds lag
    servo_gain: float = 300.0  # servoJ proportional gain (100–2000)
    gripper_port: int = 63352  # the Robotiq URCap's gripper socket
    ft_port: int | None = None  # an FT-300's stream (63351); None: the controller's getActualTCPForce
    # the gripper below an FT-300 (the 2F-140's datasheet mass): its inertia is in the stream's readings and the
    # force watch removes it; the controller's own TCP force has the payload model's, so 0 there
    gripper_mass_kg: float = 1.0
    tcp_check_mm: float = 1.0  # the controller's TCP and our forward kinematics must agree within this
    q_home: tuple[float, ...] = DEFAULT_Q_HOME
    spec_path: Path = ROBOT_DIR / "ur5_2f140.json"
    grip_force_n: float = 20.0  # as the simulated gripper: holds every part without denting the teeth
    hold_min_gap_m: float = 0.002

    def __post_init__(self) -> None:
        if self.frequency_hz <= 0:
            raise UserError(f"the UR control frequency must be positive, got {self.frequency_hz}")
        if len(self.q_home) != 6:
            raise UserError(f"q_home needs 6 joint angles, got {len(self.q_home)}")


def parse_robot(uri: str) -> URConfig:
    """``ur:HOST`` or ``ur:HOST:HZ`` (e.g. ``ur:192.168.1.10:500`` for an e-Series) → :class:`URConfig`."""
    m = re.fullmatch(r"ur:([A-Za-z0-9_.\-]+)(?::(\d+(?:\.\d+)?))?", uri)
    if m is None:
        raise UserError(f"--robot {uri!r}: expected ur:HOST or ur:HOST:HZ (e.g. ur:192.168.1.10:500)")
    return URConfig(m.group(1), float(m.group(2)) if m.group(2) else 125.0)


def _import(module: str, extra: str):
    try:
        return __import__(module)
    except ImportError as e:
        raise UserError(f"{module} is not installed; a real cell needs it: pip install {extra}") from e


# --------------------------------------------------------------------------- the gripper's socket
class RobotiqSocket:
    """A Robotiq 2F gripper through the URCap's ASCII socket: ``SET POS 128 SPE 255 FOR 50 GTO 1`` → ``ack``,
    ``GET POS`` → ``POS 128``. Positions 0 (open) … 255 (closed); OBJ: 0 moving, 1 stopped on an object while
    opening, 2 while closing, 3 at the requested position."""

    MOVING, OBJECT_OPENING, OBJECT_CLOSING, AT_POSITION = 0, 1, 2, 3
    FORCE_N = (10.0, 125.0)  # 2F-140 grip force at FOR 0 and 255
    SPEED_M_S = (0.030, 0.250)  # at SPE 0 and 255

    def __init__(self, host: str, port: int = 63352, timeout_s: float = 2.0, stroke_m: float = 0.140):
        self.stroke_m = float(stroke_m)
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self._lock = threading.Lock()
        self._buf = b""
        self.pos_open, self.pos_closed = 0, 255

    def _request(self, line: str) -> str:
        with self._lock:
            self.sock.sendall((line + "\n").encode("ascii"))
            while b"\n" not in self._buf and not self._buf.endswith(b"ack"):
                chunk = self.sock.recv(1024)
                if not chunk:
                    raise ConnectionError("the gripper closed its socket")
                self._buf += chunk
            if b"\n" in self._buf:
                reply, self._buf = self._buf.split(b"\n", 1)
            else:
                reply, self._buf = self._buf, b""
        return reply.decode("ascii").strip()

    def set(self, **values: int) -> None:
        reply = self._request("SET " + " ".join(f"{k.upper()} {int(v)}" for k, v in values.items()))
        if reply != "ack":
            raise ConnectionError(f"the gripper did not acknowledge SET {values}: {reply!r}")

    def get(self, name: str) -> int:
        reply = self._request(f"GET {name.upper()}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != name.upper():
            raise ConnectionError(f"unexpected reply to GET {name.upper()}: {reply!r}")
        return int(parts[1])

    def activate(self, timeout_s: float = 5.0) -> None:
        """Activate (clears a fault); the gripper is ready when STA reads 3."""
        self.set(act=1)
        t0 = time.monotonic()
        while self.get("sta") != 3:
            if time.monotonic() - t0 > timeout_s:
                raise ConnectionError(f"the gripper did not activate within {timeout_s:g} s")
            time.sleep(0.01)

    # the 2F-140's pads move on a linkage; its stroke is close to linear in the position register
    def gap_m(self, pos: int | None = None) -> float:
        pos = self.get("pos") if pos is None else pos
        f = (pos - self.pos_open) / max(1, self.pos_closed - self.pos_open)
        return float(np.clip(1.0 - f, 0.0, 1.0)) * self.stroke_m

    def position_for_gap(self, gap_m: float) -> int:
        f = 1.0 - float(np.clip(gap_m / self.stroke_m, 0.0, 1.0))
        return int(round(self.pos_open + f * (self.pos_closed - self.pos_open)))

    @classmethod
    def register(cls, value: float, span: tuple[float, float]) -> int:
        return int(round(255 * float(np.clip((value - span[0]) / (span[1] - span[0]), 0.0, 1.0))))

    def go(self, gap_m: float, force_n: float, speed_m_s: float = 0.15) -> int:
        """Start a move to the gap ``gap_m`` with at most ``force_n`` per finger; returns the position sent."""
        pos = self.position_for_gap(gap_m)
        force = self.register(force_n, self.FORCE_N)  # "for" is a Python keyword
        self.set(pos=pos, spe=self.register(speed_m_s, self.SPEED_M_S), **{"for": force}, gto=1)
        return pos

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------- an FT-300's stream
class FT300Stream:
    """The latest wrench of a Robotiq FT-300 streaming ``(Fx , Fy , Fz , Mx , My , Mz)`` lines (N, N·m, sensor
    frame) at 100 Hz on port 63351, read by a background thread."""

    _LINE = re.compile(r"\(\s*([-\d.eE+]+)" + r"\s*,\s*([-\d.eE+]+)" * 5 + r"\s*\)")

    def __init__(self, host: str, port: int = 63351, timeout_s: float = 2.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.wrench = np.zeros(6)
        self.readings = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        buf = ""
        while not self._stop.is_set():
            try:
                chunk = self.sock.recv(4096)
            except (TimeoutError, OSError):
                continue
            if not chunk:
                return
            *lines, buf = (buf + chunk.decode("ascii", "replace")).split("\n")
            for line in lines:
                m = self._LINE.search(line)
                if m:
                    self.wrench = np.array([float(g) for g in m.groups()])
                    self.readings += 1

    def force(self) -> np.ndarray:
        return self.wrench[:3].copy()

    def close(self) -> None:
        self._stop.set()
        self.sock.close()


# --------------------------------------------------------------------------- the arm
class URRobot(ArmKinematics):
    """A UR5 and its 2F gripper behind ``hardware.Robot`` and ``hardware.Gripper``.

    ``control`` and ``receive`` are ur_rtde's ``RTDEControlInterface`` and ``RTDEReceiveInterface`` (made from
    ``cfg.host`` when not given); ``gripper`` a :class:`RobotiqSocket`; ``ft`` an :class:`FT300Stream` or None
    (the controller's own TCP force, base frame, turned here into the sensor frame)."""

    def __init__(self, cfg: URConfig, control=None, receive=None, gripper: RobotiqSocket | None = None,
                 ft: FT300Stream | None = None):
        self.cfg = cfg
        self.spec = load_spec(cfg.spec_path)
        if control is None or receive is None:
            rtde_control = _import("rtde_control", "ur_rtde")
            rtde_receive = _import("rtde_receive", "ur_rtde")
            control = control or rtde_control.RTDEControlInterface(cfg.host, cfg.frequency_hz)
            receive = receive or rtde_receive.RTDEReceiveInterface(cfg.host, cfg.frequency_hz)
        self.control, self.receive = control, receive
        self.gripper = gripper if gripper is not None else RobotiqSocket(cfg.host, cfg.gripper_port)
        self.ft = ft
        self.dt = 1.0 / cfg.frequency_hz
        self.tool_mass_kg = cfg.gripper_mass_kg if ft is not None else 0.0  # whose inertia the readings hold
        self.force_watch = None  # the controller's F/T watch (safety.ForceMonitor sets it)
        self._hooks: list[Callable[[], None]] = []
        self._q_cmd: np.ndarray | None = None
        self._commanded = False  # a target was sent in this period
        self._bias = np.zeros(3)  # the FT-300's tare (the controller tares its own with zeroFtSensor)
        self._finger_force_n = cfg.grip_force_n
        # the controller's TCP is ours, so that its TCP force and pose are at our TCP
        self.control.setTcp(ur_pose_from_matrix(self.spec.T_flange_tcp))
        self._check_kinematics()
        self._t_period = self.control.initPeriod()
        self._periods = 0  # periods kept so far (the controller's clock, as ur_rtde's time points are opaque)
        self._stopped_at: int | None = None  # the period in which the protective stop was first read

    def _next_period(self) -> None:
        self.control.waitPeriod(self._t_period)
        self._t_period = self.control.initPeriod()
        self._periods += 1

    def _wait_period(self) -> None:
        """A period with the arm stopped: nothing is sent; the control hooks still read the wrist."""
        self._next_period()
        for hook in list(self._hooks):
            hook()

    def _check_kinematics(self) -> None:
        """Our model's TCP for the measured joints against the controller's: a different arm (a UR5e's DH, a
        UR10) or a TCP set elsewhere would put every goal off by that much."""
        T_ours = self.fk()
        T_ctrl = matrix_from_ur_pose(self.receive.getActualTCPPose())
        d_mm = 1000 * float(np.linalg.norm(T_ours[:3, 3] - T_ctrl[:3, 3]))
        if d_mm > self.cfg.tcp_check_mm:
            raise UserError(f"the controller's TCP is {d_mm:.1f} mm from the model's ({self.cfg.spec_path.name}) at "
                            f"the same joints: a different arm or TCP; check the robot model")

    @property
    def q_home(self) -> np.ndarray:
        return np.asarray(self.cfg.q_home, float)

    # ------------------------------------------------------------------ Robot
    def joint_positions(self) -> np.ndarray:
        return np.asarray(self.receive.getActualQ(), float)

    def command_joints(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """The joint target for the coming period: one servoJ (its speed and acceleration arguments are unused
        by the controller; ``time`` is the period, so the arm reaches each target as the next one arrives)."""
        q = np.asarray(q, float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 6 finite joint angles, got {q}")
        if np.any(q < self.spec.lower - 1e-9) or np.any(q > self.spec.upper + 1e-9):
            raise ValueError(f"joint target {np.round(q, 4).tolist()} outside the limits")
        self._q_cmd = q
        self.control.servoJ(q.tolist(), 0.5, 0.5, self.dt, self.cfg.servo_lookahead_s, self.cfg.servo_gain)
        self._commanded = True

    def step_control(self, n: int = 1) -> None:
        """Let ``n`` periods pass on the controller's clock. A period without a new target repeats the last one
        (servoJ must be fed every period or the arm stops with a jerk). The protective stop is read every
        period; the control hooks (the force watch) run at its end."""
        for _ in range(n):
            if not self._commanded:
                q = self._q_cmd if self._q_cmd is not None else self.joint_positions()
                self.control.servoJ(q.tolist(), 0.5, 0.5, self.dt, self.cfg.servo_lookahead_s, self.cfg.servo_gain)
                self._q_cmd = q
            self._next_period()
            self._commanded = False
            if self.receive.isProtectiveStopped():
                if self._stopped_at is None:
                    self._stopped_at = self._periods
                    self.control.servoStop()
                raise ProtectiveStop(f"the UR's protective stop (safety mode {self.receive.getSafetyMode()}): "
                                     "a contact on the arm")
            for hook in list(self._hooks):
                hook()

    def unlock_protective_stop(self, unlock_after_s: float = 5.0, timeout_s: float = 2.0) -> float:
        """Unlock a protective stop over the dashboard once the controller allows it (``unlock_after_s`` after the
        stop; it answers "Cannot unlock protective stop until 5s after occurrence" before), then upload the RTDE
        control script again (the stop ended it) and take targets from where the arm stands. Returns the seconds
        waited; raises ProtectiveStop if the arm is still stopped ``timeout_s`` after the unlock."""
        if self._stopped_at is None and not self.receive.isProtectiveStopped():
            return 0.0
        k0 = self._periods
        stopped_at = k0 if self._stopped_at is None else self._stopped_at
        while (self._periods - stopped_at) * self.dt < unlock_after_s - 1e-9:  # periods kept while it waits
            self._wait_period()
        self.control.unlockProtectiveStop()
        for _ in range(max(1, round(timeout_s / self.dt))):
            if not self.receive.isProtectiveStopped():
                break
            self._wait_period()
        else:
            raise ProtectiveStop("the UR's protective stop could not be unlocked: clear it on the teach pendant")
        self.control.reuploadScript()
        self._stopped_at = None
        self._q_cmd, self._commanded = self.joint_positions(), False
        return (self._periods - k0) * self.dt

    def add_control_hook(self, hook: Callable[[], None]) -> None:
        self._hooks.append(hook)

    def remove_control_hook(self, hook: Callable[[], None]) -> None:
        if hook in self._hooks:
            self._hooks.remove(hook)

    def R_base_sensor(self) -> np.ndarray:
        """The sensor (= flange) frame in the base frame, from the measured joints."""
        return (self.fk() @ G.invert(self.spec.T_flange_tcp))[:3, :3]

    def wrist_force(self) -> np.ndarray:
        """Force (3,) N in the sensor frame, tared: the FT-300's stream, or the controller's TCP force (base
        frame: turned into the sensor frame)."""
        if self.ft is not None:
            return self.ft.force() - self._bias
        return self.R_base_sensor().T @ np.asarray(self.receive.getActualTCPForce(), float)[:3]

    def tare(self) -> None:
        """Zero the sensor on the present load: the controller's zeroFtSensor (its TCP force), or the FT-300's
        reading now as its bias."""
        if self.ft is not None:
            self._bias = self.ft.force()
        else:
            self.control.zeroFtSensor()

    # ------------------------------------------------------------------ Gripper
    def finger_gap_m(self) -> float:
        return self.gripper.gap_m()

    def hold_fingers(self) -> None:
        self.gripper.go(self.finger_gap_m(), self._finger_force_n)

    def _wait_gripper(self, timeout_s: float, stop_if: Callable[[], bool] | None) -> int | None:
        """Periods pass (the arm held, the watch reading) until the gripper reports it stopped; its OBJ value, or
        None if ``stop_if`` ended the wait (the fingers then held where they are)."""
        for _ in range(max(1, math.ceil(timeout_s / self.dt))):
            self.step_control()
            if stop_if is not None and stop_if():
                self.hold_fingers()
                return None
            obj = self.gripper.get("obj")
            if obj != RobotiqSocket.MOVING:
                return obj
        return self.gripper.get("obj")

    def open(self, width_m: float | None = None, timeout_s: float = 1.5, force_n: float | None = None,
             stop_if: Callable[[], bool] | None = None) -> float:
        gap = 2 * self.spec.finger_stroke_m if width_m is None else float(width_m)
        self._finger_force_n = self.cfg.grip_force_n if force_n is None else float(force_n)
        self.gripper.go(gap, self._finger_force_n)
        self._wait_gripper(timeout_s, stop_if)
        return self.finger_gap_m()

    def close(self, force_limit_n: float | None = None, timeout_s: float = 1.5,
              stop_if: Callable[[], bool] | None = None) -> bool:
        self._finger_force_n = self.cfg.grip_force_n if force_limit_n is None else float(force_limit_n)
        self.gripper.go(0.0, self._finger_force_n)
        obj = self._wait_gripper(timeout_s, stop_if)
        if obj is None:
            return False
        return obj == RobotiqSocket.OBJECT_CLOSING and self.finger_gap_m() > self.cfg.hold_min_gap_m

    def shutdown(self) -> None:
        self.control.servoStop()
        self.control.stopScript()
        self.gripper.close()
        if self.ft is not None:
            self.ft.close()


# --------------------------------------------------------------------------- the camera
@dataclass
class Frame:
    rgb: np.ndarray
    depth_m: np.ndarray


class RealSenseCamera:
    """An Intel RealSense (D4xx/L515) through pyrealsense2: colour and depth aligned to colour at ``fps``; the
    intrinsics are the colour stream's, the extrinsics (T_base_cam) a hand–eye calibration's ``camera.json``."""

    def __init__(self, camera_json: dict, rs=None, serial: str | None = None):
        self.rs = rs or _import("pyrealsense2", "pyrealsense2")
        w, h, fps = int(camera_json["width"]), int(camera_json["height"]), int(round(camera_json.get("fps", 30)))
        self.pipeline = self.rs.pipeline()
        config = self.rs.config()
        if serial:
            config.enable_device(serial)
        config.enable_stream(self.rs.stream.depth, w, h, self.rs.format.z16, fps)
        config.enable_stream(self.rs.stream.color, w, h, self.rs.format.rgb8, fps)
        profile = self.pipeline.start(config)
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self.align = self.rs.align(self.rs.stream.color)
        intr = profile.get_stream(self.rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._json = {**camera_json, "fx": intr.fx, "fy": intr.fy, "cx": intr.ppx, "cy": intr.ppy,
                      "width": intr.width, "height": intr.height}

    def render(self) -> Frame:
        frames = self.align.process(self.pipeline.wait_for_frames())
        rgb = np.asanyarray(frames.get_color_frame().get_data()).copy()
        depth = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float32) * self.depth_scale
        return Frame(rgb, depth)

    def camera_json(self) -> dict:
        return dict(self._json)

    def close(self) -> None:
        self.pipeline.stop()


# --------------------------------------------------------------------------- the cell
@dataclass
class URCell:
    """The real cell as the executor holds it (``hardware.ExecutionCell``): the robot, the camera, wall time."""

    robot: URRobot
    camera: object  # hardware.Camera
    clock: Callable[[], float] = time.monotonic
    _t0: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        self._t0 = self.clock()

    @property
    def t_s(self) -> float:
        return self.clock() - self._t0

    def render(self):
        return self.camera.render()

    def camera_json(self) -> dict:
        return self.camera.camera_json()

    def close(self) -> None:
        self.robot.shutdown()
        close = getattr(self.camera, "close", None)
        if close is not None:
            close()


def connect(uri: str, camera_json_path: Path) -> URCell:
    """The real cell of ``execute --robot ur:HOST --camera-json FILE``."""
    import json

    cfg = parse_robot(uri)
    path = Path(camera_json_path)
    if not path.is_file():
        raise UserError(f"--camera-json {path}: no such file (the calibrated camera.json of this cell)")
    cam = json.loads(path.read_text())
    missing = [k for k in ("width", "height", "T_base_cam") if k not in cam]
    if missing:
        raise UserError(f"{path}: missing {', '.join(missing)}")
    robot = URRobot(cfg, ft=FT300Stream(cfg.host, cfg.ft_port) if cfg.ft_port else None)
    robot.gripper.activate()
    return URCell(robot, RealSenseCamera(cam))
