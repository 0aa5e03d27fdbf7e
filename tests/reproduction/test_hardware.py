"""The hardware boundary (pipeline/reproduction/hardware.py) and the real cell behind it (ur.py), without hardware:
the executor needs nothing of the simulated cell beyond the protocols; the UR backend's command stream, rate
keeping, force frames and protective stop against a recording fake of ur_rtde's interfaces; the Robotiq socket
protocol and the FT-300 stream against small TCP servers on localhost."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from gt_helpers import GroundTruthObserver, synthetic_skill
from scipy.spatial.transform import Rotation

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.reproduction import hardware as H
from pipeline.reproduction.belief import Belief
from pipeline.reproduction.executor import ExecConfig, Executor
from pipeline.reproduction.motion import Servo
from pipeline.reproduction.safety import ForceMonitor
from pipeline.reproduction.scenarios import allow_sleep
from pipeline.reproduction.ur import FT300Stream, RobotiqSocket, URCell, URConfig, URRobot, parse_robot
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.kinematics import dh_fk, load_spec
from pipeline.sim.robot import RobotConfig

SPEC = load_spec()
Q_HOME = np.asarray(RobotConfig().q_home)


# --------------------------------------------------------------------------- pose conversions
def test_ur_poses_convert_to_matrices_and_back():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = Rotation.random(random_state=rng)
        if R.magnitude() > math.pi - 1e-3:
            continue
        pose = [*rng.uniform(-0.8, 0.8, 3), *R.as_rotvec()]
        T = H.matrix_from_ur_pose(pose)
        np.testing.assert_allclose(T[:3, :3], R.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(H.ur_pose_from_matrix(T), pose, atol=1e-9)
    # the tool pointing straight down, turned a quarter about base z: UR's p[.., 0, π, 0] then rz
    T = G.make_T(G.rot_z(math.pi / 2) @ np.diag([1.0, -1.0, -1.0]), [0.4, 0.1, 0.3])
    back = H.matrix_from_ur_pose(H.ur_pose_from_matrix(T))
    np.testing.assert_allclose(back, T, atol=1e-12)
    with pytest.raises(ValueError):
        H.matrix_from_ur_pose([0, 0, 0])


# --------------------------------------------------------------------------- a recording fake of ur_rtde
class FakeRTDE:
    """ur_rtde's RTDEControlInterface and RTDEReceiveInterface as one recording object: the arm reaches each
    servoJ target by the end of its period; the controller's clock advances one period per waitPeriod."""

    def __init__(self, q=Q_HOME, tcp_error_m: float = 0.0, dt: float = 1 / 125):
        self.q = np.asarray(q, float).copy()
        self.target = self.q.copy()
        self.calls: list[tuple] = []
        self.tcp = np.eye(4)
        self.tcp_error_m = tcp_error_m
        self.force_base = np.zeros(6)
        self.protective = False
        self.clock, self.dt = 0.0, dt

    # control
    def setTcp(self, pose):
        self.calls.append(("setTcp", list(pose)))
        self.tcp = H.matrix_from_ur_pose(pose)

    def servoJ(self, q, speed, acc, time_s, lookahead, gain):
        self.calls.append(("servoJ", list(q), time_s, lookahead, gain))
        self.target = np.asarray(q, float)

    def initPeriod(self):
        self.calls.append(("initPeriod", self.clock))
        return self.clock

    def waitPeriod(self, t_start):
        self.calls.append(("waitPeriod", t_start))
        assert t_start == self.clock, "waitPeriod must be given the start of this period"
        self.clock += self.dt
        self.q = self.target.copy()

    def servoStop(self, *a):
        self.calls.append(("servoStop",))

    def stopScript(self):
        self.calls.append(("stopScript",))

    def unlockProtectiveStop(self):
        self.calls.append(("unlockProtectiveStop", self.clock))
        self.protective = False

    def reuploadScript(self):
        self.calls.append(("reuploadScript",))

    def zeroFtSensor(self):
        self.calls.append(("zeroFtSensor",))
        self.force_base = np.zeros(6)

    # receive
    def getActualQ(self):
        return self.q.tolist()

    def getActualTCPPose(self):
        T = dh_fk(self.q, SPEC) @ self.tcp
        T[0, 3] += self.tcp_error_m
        return H.ur_pose_from_matrix(T)

    def getActualTCPForce(self):
        return self.force_base.tolist()

    def isProtectiveStopped(self):
        return self.protective

    def getSafetyMode(self):
        return 3 if self.protective else 1

    def names(self):
        return [c[0] for c in self.calls]


class FakeGripper:
    """RobotiqSocket's calls, without a socket (the socket protocol has its own test below)."""

    def __init__(self, gap_m=0.14):
        self.gap = gap_m
        self.moves: list[tuple] = []

    def gap_m(self):
        return self.gap

    def go(self, gap_m, force_n):
        self.moves.append((gap_m, force_n))
        self.gap = gap_m

    def get(self, name):
        return RobotiqSocket.AT_POSITION

    def close(self):
        pass


def _ur(**fake) -> tuple[URRobot, FakeRTDE]:
    f = FakeRTDE(**fake)
    return URRobot(URConfig("fake"), control=f, receive=f, gripper=FakeGripper()), f


def test_both_cells_implement_the_hardware_protocols():
    robot, _ = _ur()
    cell = Cell(CellConfig(camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny")))
    try:
        for r in (robot, cell.robot):
            assert isinstance(r, H.Robot) and isinstance(r, H.Gripper)
        assert isinstance(cell, H.ExecutionCell)
        assert isinstance(URCell(robot, camera=None), H.ExecutionCell)
    finally:
        cell.close()


def test_a_motion_streams_one_servoJ_per_period_on_the_controller_clock():
    robot, f = _ur()
    assert ("setTcp", H.ur_pose_from_matrix(SPEC.T_flange_tcp)) in f.calls  # the controller's TCP is ours
    mon = ForceMonitor(robot, 10.0, clock=lambda: f.clock)
    servo = Servo(robot, mon)
    servo.sync()
    T_goal = robot.fk() @ G.make_T(np.eye(3), [0.05, -0.03, 0.04])
    f.calls.clear()
    assert servo.line(T_goal, speed_m_s=0.1) == "ok"
    names = f.names()
    periods = names.count("waitPeriod")
    assert periods == names.count("servoJ") == names.count("initPeriod") and periods >= 0.07 / 0.1 / robot.dt
    # the order within every period: target, wait for the tick, start the next period
    assert names[:3] == ["servoJ", "waitPeriod", "initPeriod"] and names[-3:] == names[:3]
    servos = [c for c in f.calls if c[0] == "servoJ"]
    assert all(c[2] == pytest.approx(1 / 125) and c[3] == 0.1 and c[4] == 300 for c in servos)
    steps = np.abs(np.diff([c[1] for c in servos], axis=0))
    assert np.all(steps <= SPEC.velocity * robot.dt + 1e-9)  # never faster than a joint can go
    np.testing.assert_allclose(robot.fk()[:3, 3], T_goal[:3, 3], atol=1e-6)
    assert len(mon.trace.t_s) == periods  # the force watch read every period


def test_a_period_without_a_new_target_repeats_the_last_one():
    robot, f = _ur()
    robot.command_joints(Q_HOME + 0.001)
    robot.step_control(3)
    servos = [c for c in f.calls if c[0] == "servoJ"]
    assert len(servos) == 3 and all(np.allclose(c[1], Q_HOME + 0.001) for c in servos)


def test_the_wrist_force_is_the_controller_tcp_force_in_the_sensor_frame_and_the_watch_stops_on_it():
    robot, f = _ur()
    f.force_base[:3] = [3.0, -1.0, 4.0]  # the controller's TCP force is in the base frame
    np.testing.assert_allclose(robot.R_base_sensor() @ robot.wrist_force(), [3.0, -1.0, 4.0], atol=1e-12)
    robot.tare()
    assert f.names()[-1] == "zeroFtSensor" and np.allclose(robot.wrist_force(), 0)
    mon = ForceMonitor(robot, 10.0, clock=lambda: f.clock)
    mon.rebase("transport")
    servo = Servo(robot, mon)
    servo.sync()
    f.force_base[:3] = [0.0, 0.0, 16.0]  # a push of 16 N from below: over the 15 N limit in one reading
    servo.hold(0.1)
    assert mon.hit and mon.stops and mon.stops[0].trigger_n == pytest.approx(16.0)


def test_the_arms_protective_stop_ends_the_motion():
    robot, f = _ur()
    robot.step_control()
    f.protective = True
    with pytest.raises(H.ProtectiveStop, match="protective stop"):
        robot.step_control()
    assert "servoStop" in f.names()


def test_the_protective_stop_is_unlocked_5s_after_it_and_the_control_script_restarts():
    """The controller refuses an unlock for 5 s after the stop: the periods are kept (the force watch reads on)
    until then, the dashboard's unlock follows, the RTDE script that the stop ended is uploaded again, and the next
    target starts from where the arm stands."""
    robot, f = _ur()
    mon = ForceMonitor(robot, 10.0, clock=lambda: f.clock)
    robot.step_control()
    f.protective = True
    with pytest.raises(H.ProtectiveStop):
        robot.step_control()
    t_stop, n_read = f.clock, len(mon.trace.t_s)
    f.calls.clear()
    waited = robot.unlock_protective_stop()
    (unlock,) = [c for c in f.calls if c[0] == "unlockProtectiveStop"]
    assert unlock[1] - t_stop == pytest.approx(5.0, abs=robot.dt) and waited == pytest.approx(5.0, abs=robot.dt)
    assert f.names().index("reuploadScript") > f.names().index("unlockProtectiveStop")
    assert "servoJ" not in f.names()  # nothing is sent to a stopped arm
    assert len(mon.trace.t_s) - n_read == round(5.0 / robot.dt)  # every period of the wait was read
    robot.step_control()
    servo = [c for c in f.calls if c[0] == "servoJ"]
    assert len(servo) == 1 and np.allclose(servo[0][1], f.q)
    assert robot.unlock_protective_stop() == 0.0


def test_a_protective_stop_that_will_not_unlock_is_left_to_a_person():
    robot, f = _ur()
    f.protective = True
    f.unlockProtectiveStop = lambda: None  # the controller keeps it (a contact still there)
    with pytest.raises(H.ProtectiveStop):
        robot.step_control()
    with pytest.raises(H.ProtectiveStop, match="teach pendant"):
        robot.unlock_protective_stop()


def test_a_different_arm_or_tcp_is_refused_when_connecting():
    with pytest.raises(UserError, match="5.0 mm from the model"):
        _ur(tcp_error_m=0.005)


def test_robot_addresses():
    assert parse_robot("ur:192.168.1.10").frequency_hz == 125.0
    cfg = parse_robot("ur:ur5.local:500")
    assert (cfg.host, cfg.frequency_hz) == ("ur5.local", 500.0)
    for bad in ("ur:", "ur5:host", "ur:host:fast"):
        with pytest.raises(UserError):
            parse_robot(bad)


# --------------------------------------------------------------------------- the executor sees only the protocols
class _OnlyProtocols:
    """An object that passes on only the names of a protocol (and the force watch's own slot)."""

    def __init__(self, inner, names):
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_names", set(names))

    def __getattr__(self, name):
        if name not in self._names:
            raise AttributeError(f"the executor used {name!r}, which no hardware protocol has")
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        if name != "force_watch":
            raise AttributeError(f"the executor set {name!r}")
        setattr(self._inner, name, value)


class _CellView:
    """The simulated cell as ``hardware.ExecutionCell`` has it, its robot seen through the robot protocols."""

    def __init__(self, cell):
        self._cell = cell
        self.robot = _OnlyProtocols(cell.robot, _protocol_names(H.Robot, H.Gripper) | {"force_watch"})

    @property
    def t_s(self):
        return self._cell.t_s

    def render(self):
        return self._cell.render()

    def camera_json(self):
        return self._cell.camera_json()

    def close(self):
        self._cell.close()


def _protocol_names(*protocols) -> set[str]:
    return {n for p in protocols for n in dir(p) if not n.startswith("_")} | {
        n for p in protocols for n in getattr(p, "__annotations__", {})}


def test_the_executor_grasps_and_lifts_through_the_protocols_alone():
    cell = Cell(CellConfig(robot=RobotConfig(control_hz=120.0),
                           camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny",
                                               depth_noise=False)))
    try:
        cell.add_part("baseplate", G.make_T(G.rot_z(0.2), [0.52, 0.0, 0.0003]), fixed=True)
        allow_sleep(cell, cell.add_part("shaft1", G.make_T(G.rot_z(1.0), [0.40, 0.25, 0.0003])))
        cell.step(60)
        observer = GroundTruthObserver(cell, 0.0005, math.radians(0.5))  # the test's eyes read the simulator
        ex = Executor(_CellView(cell), observer, synthetic_skill(["shaft1"]), ExecConfig())
        with pytest.raises(AttributeError, match="no hardware protocol"):
            ex.robot.body  # noqa: B018 (the view refuses what the protocols lack)
        seen = {k: o.T_base_part for k, o in ex.observer.observe(["shaft1", "baseplate"]).items()}
        ex.current = 0
        proc = ex.skill.procedures[0]
        ex.pick(proc, Belief("shaft1", T_base_ref=seen["baseplate"], goal=proc.goal_pose, seen=seen))
        assert cell.T_world("shaft1")[2, 3] > 0.09  # grasped and lifted
    finally:
        cell.close()


# --------------------------------------------------------------------------- the gripper's socket protocol
class FakeRobotiq(threading.Thread):
    """A 2F-140 behind the URCap socket: SET … → ack, GET X → 'X v'; the fingers move 8 positions per GET and
    stop on an object at ``object_pos`` while closing."""

    def __init__(self, object_pos: int | None = None):
        super().__init__(daemon=True)
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.v = {"ACT": 0, "STA": 0, "POS": 0, "PRE": 0, "OBJ": 3, "GTO": 0, "SPE": 0, "FOR": 0}
        self.object_pos = object_pos
        self.sets: list[str] = []
        self.start()

    def _advance(self):
        v = self.v
        if v["GTO"] != 1 or v["OBJ"] != 0:
            return
        step = int(np.sign(v["PRE"] - v["POS"])) * min(8, abs(v["PRE"] - v["POS"]))
        new = v["POS"] + step
        if self.object_pos is not None and step > 0 and new >= self.object_pos:
            v["POS"], v["OBJ"] = self.object_pos, 2
        elif new == v["PRE"]:
            v["POS"], v["OBJ"] = new, 3
        else:
            v["POS"] = new

    def run(self):
        conn, _ = self.srv.accept()
        buf = b""
        while True:
            data = conn.recv(1024)
            if not data:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                words = line.decode().split()
                if words[0] == "SET":
                    self.sets.append(line.decode())
                    pairs = dict(zip(words[1::2], map(int, words[2::2])))
                    if "ACT" in pairs:
                        self.v["STA"] = 3
                    if "POS" in pairs:
                        self.v["PRE"], self.v["OBJ"] = pairs.pop("POS"), 0
                    self.v.update(pairs)
                    conn.sendall(b"ack")
                else:
                    self._advance()
                    conn.sendall(f"{words[1]} {self.v[words[1]]}\n".encode())


def test_the_gripper_socket_protocol_opens_closes_on_a_part_and_holds():
    server = FakeRobotiq(object_pos=round(255 * (1 - 0.012 / 0.140)))  # a 12 mm shaft between the pads
    f = FakeRTDE()
    robot = URRobot(URConfig("fake"), control=f, receive=f, gripper=RobotiqSocket("127.0.0.1", server.port))
    robot.gripper.activate()
    assert robot.gripper.get("sta") == 3
    assert robot.open() == pytest.approx(0.140, abs=1e-9)
    assert robot.close(force_limit_n=20.0) is True
    assert robot.finger_gap_m() == pytest.approx(0.012, abs=0.140 / 255)
    last = server.sets[-1].split()
    assert last[:2] == ["SET", "POS"] and int(last[last.index("FOR") + 1]) == round(255 * 10 / 115)
    assert f.names().count("waitPeriod") > 3  # the arm's periods (and the force watch) ran while the fingers moved
    # a stop while opening holds the fingers where they are
    n = len(server.sets)
    robot.open(stop_if=lambda: True)
    assert int(server.sets[-1].split()[2]) == robot.gripper.position_for_gap(robot.finger_gap_m())
    assert len(server.sets) == n + 2
    robot.gripper.close()


class FakeFT300(threading.Thread):
    def __init__(self, lines):
        super().__init__(daemon=True)
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port, self.lines = self.srv.getsockname()[1], lines
        self.start()

    def run(self):
        conn, _ = self.srv.accept()
        for line in self.lines:
            conn.sendall(line.encode())
            time.sleep(0.005)
        time.sleep(1.0)
        conn.close()


def test_the_ft300_stream_is_read_and_tared():
    server = FakeFT300(["( 1.00 , -2.50 , 30.2", "5 , 0.01 , 0.02 , -0.03 )\n", "garbage\n",
                        "( 1.50 , -2.00 , 31.00 , 0.01 , 0.02 , -0.03 )\n"])
    ft = FT300Stream("127.0.0.1", server.port)
    t0 = time.monotonic()
    while ft.readings < 2 and time.monotonic() - t0 < 2.0:
        time.sleep(0.01)
    assert ft.readings == 2  # a line split across packets is joined, a malformed one skipped
    np.testing.assert_allclose(ft.force(), [1.5, -2.0, 31.0])
    f = FakeRTDE()
    robot = URRobot(URConfig("fake"), control=f, receive=f, gripper=FakeGripper(), ft=ft)
    robot.tare()
    np.testing.assert_allclose(robot.wrist_force(), 0.0)
    assert "zeroFtSensor" not in f.names()
    ft.close()


# --------------------------------------------------------------------------- execute --robot ur:HOST
def test_a_real_run_without_ur_rtde_installed_is_one_clear_error(tmp_path):
    try:
        import rtde_control  # noqa: F401
        pytest.skip("ur_rtde is installed here")
    except ImportError:
        pass
    from pipeline.reproduction.batch import run_real

    synthetic_skill(["shaft1"]).save(tmp_path / "skill" / "skill.json")
    (tmp_path / "camera.json").write_text('{"width": 640, "height": 480, "T_base_cam": [[1,0,0,0],[0,1,0,0],'
                                          '[0,0,1,0],[0,0,0,1]]}')
    with pytest.raises(UserError, match="rtde_control is not installed.*pip install ur_rtde"):
        run_real(tmp_path / "skill", tmp_path / "exec", "ur:127.0.0.1", tmp_path / "camera.json")
    assert not (tmp_path / "exec").exists()


class _Blind:
    def observe(self, labels, hints=None):
        return {}


@pytest.mark.parametrize("unlocks", [True, False])
def test_a_real_run_unlocks_the_arms_protective_stop_and_goes_on_or_ends_with_its_report(tmp_path, unlocks):
    """A person leant on the arm before it started: the first procedure fails on the protective stop; unlocked 5 s
    later, the run goes on with the next one; a stop the controller will not unlock ends the run, reported."""
    from pipeline.reproduction.batch import run_real

    synthetic_skill(["shaft1", "gear1"]).save(tmp_path / "skill" / "skill.json")
    f = FakeRTDE()
    robot = URRobot(URConfig("fake"), control=f, receive=f, gripper=FakeGripper())
    f.protective = True
    if not unlocks:
        f.unlockProtectiveStop = lambda: None
    rep = run_real(tmp_path / "skill", tmp_path / "exec", "ur:fake", tmp_path / "camera.json",
                   connect=lambda uri, path: URCell(robot, camera=None, clock=lambda: f.clock),
                   observer_factory=lambda cell: _Blind())
    first, second = rep.cases[0].procedures
    assert not first.success and first.collision
    if unlocks:
        assert "protective stop" in first.reason and "protective stop unlocked after 5.0 s" in first.reaction
        assert first.stops[0]["by"] == "protective stop"
        assert "not attempted" not in second.reason and "protective stop" not in second.reason
    else:
        assert "teach pendant" in first.reason and "not attempted" in second.reason
    assert (tmp_path / "exec" / "execute.json").is_file()
    assert f.names()[-2:] == ["servoStop", "stopScript"]  # the cell was shut down
