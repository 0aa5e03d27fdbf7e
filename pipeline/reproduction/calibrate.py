"""Hand–eye calibration of the static camera (eye-to-hand): where the camera is in the robot's base frame.

    python cli.py calibrate --out runs/calib                    # the simulated cell (its true pose kept for scoring)
    python cli.py calibrate --out cell/ --robot ur:HOST --camera-json cell/rough_camera.json

The robot carries a marker board (``BOARD``: 3×3 ArUco markers of 30 mm, OpenCV's 4×4 dictionary) fixed to the
gripper, and shows it to the camera in ``poses`` poses around the work area, each tilted up to ``tilt_deg``
about a random axis. At each, after the arm has come to rest, the board's pose in the camera comes from its
marker corners (``cv2.aruco`` + ``cv2.solvePnP``). With the TCP poses from the robot's kinematics, OpenCV's
``calibrateHandEye`` (Park–Martin) solves AX = XB; fed the base-in-gripper poses (the inverse of the usual
input), it returns the camera in the base frame (eye-to-hand). Where the board sits on the gripper need not be
known; only roughly which way it faces (``CalibrationConfig.board_normal_tcp``) and roughly where the camera is
(the camera.json before calibration), to turn the board towards it.

Residual, measurable on a real cell: with the solution, every pose gives the board's place on the gripper; their
spread (RMS, mm and degrees) is how far the data disagree with one rigid mount. In simulation,
``calibration.json`` also holds ``error_mm`` and ``error_deg`` against the true camera pose (scoring only).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.reproduction.observer import mean_pose

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BoardSpec:
    """An ArUco grid board: ``markers`` × ``markers`` of ``marker_m`` with ``gap_m`` between them."""

    markers: int = 4
    marker_m: float = 0.035
    gap_m: float = 0.007
    dictionary: str = "DICT_4X4_50"

    @property
    def side_m(self) -> float:
        return self.markers * self.marker_m + (self.markers - 1) * self.gap_m

    def cv_board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.GridBoard((self.markers, self.markers), self.marker_m, self.gap_m, d)


BOARD = BoardSpec()


@dataclass
class CalibrationConfig:
    poses: int = 24  # board views (at least 3 with rotations about two different axes; more average noise)
    centre_base_m: tuple[float, float, float] = (0.55, 0.08, 0.25)  # where the board is shown: above the work area
    spread_m: float = 0.08  # TCP positions drawn within ± this of the centre (per axis)
    tilt_deg: float = 35.0  # and tilted up to this about a random horizontal axis
    # the board faces along this direction of the TCP frame (the sim's mount: sideways and 30° up)
    board_normal_tcp: tuple[float, float, float] = (0.866, 0.0, -0.5)
    settle_s: float = 0.3  # rest after each move before the camera looks
    min_markers: int = 4  # a view with fewer markers found is skipped
    speed_m_s: float = 0.15
    use_depth: bool = True  # the board's distance from the depth camera (board_pose)


@dataclass
class Calibration:
    T_base_cam: np.ndarray
    views: int  # board views used
    residual_mm: float  # RMS spread of the board's place on the gripper over the views
    residual_deg: float
    skipped: list[str]

    def to_json(self) -> dict:
        return {"T_base_cam": np.asarray(self.T_base_cam).tolist(), "views": self.views,
                "residual_mm": round(self.residual_mm, 3), "residual_deg": round(self.residual_deg, 4),
                "skipped": list(self.skipped), "method": "cv2.calibrateHandEye (Park), eye-to-hand",
                "board": {"markers": BOARD.markers, "marker_m": BOARD.marker_m, "gap_m": BOARD.gap_m,
                          "dictionary": BOARD.dictionary}}


def board_pose(rgb: np.ndarray, K: np.ndarray, min_markers: int = 4,
               depth_m: np.ndarray | None = None) -> tuple[np.ndarray | None, int]:
    """T_cam_board from one frame (None if fewer than ``min_markers`` markers are found) and the marker count.

    The corners fix the board's direction and orientation well but its distance only to about 1 % (a 16 cm board
    at 0.75 m spans ~130 px) and its tilt to a few tenths of a degree. With ``depth_m``, both come from the depth
    camera instead: a plane fitted to the thousands of depth pixels on the board (each a ~2 mm draw) gives the
    face's normal and distance; the corners keep the turn in the plane and the position across the view."""
    import cv2

    board = BOARD.cv_board()
    detector = cv2.aruco.ArucoDetector(board.getDictionary(), cv2.aruco.DetectorParameters())
    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    corners, ids, _ = detector.detectMarkers(gray)
    n = 0 if ids is None else len(ids)
    if n < min_markers:
        return None, n
    obj, img = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, np.asarray(K, float), None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None, n
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.asarray(K, float), None, rvec, tvec)
    T = G.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
    if depth_m is not None:
        T = _fit_to_depth(T, img.reshape(-1, 2), np.asarray(K, float), depth_m)
    return T, n


def _fit_to_depth(T_cam_board: np.ndarray, corners_px: np.ndarray, K: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """The pose moved onto the plane the depth camera measures inside the markers' hull: its face turned to the
    fitted normal (its turn in the plane kept) and shifted along the viewing ray onto the plane."""
    import cv2

    mask = np.zeros(depth_m.shape, np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(corners_px.astype(np.float32)).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8))  # off the board's edges (flying pixels, holes)
    v, u = np.nonzero((mask > 0) & (depth_m > 0))
    if len(u) < 100:
        return T_cam_board
    P = G.backproject(K, np.stack([u, v], axis=1).astype(float), depth_m[v, u].astype(float))
    c = np.median(P, axis=0)
    normal = np.linalg.svd(P - c, full_matrices=False)[2][2]
    R = T_cam_board[:3, :3]
    normal = normal if normal @ R[:, 2] > 0 else -normal
    if np.degrees(np.arccos(np.clip(normal @ R[:, 2], -1, 1))) > 10:  # the plane is not the board's (occluded)
        return T_cam_board
    R = G.align_axis(R, normal)
    t = T_cam_board[:3, 3]
    t = t * float((normal @ c) / (normal @ t))  # along the ray through the board's origin, onto the plane
    return G.make_T(R, t)


def plan_views(cfg: CalibrationConfig, T_base_cam_prior: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """TCP poses (T_base_tcp) that show the board to the camera: around the centre, the TCP's approach axis
    down, turned about the vertical so the board faces the camera (as the prior has it), then tilted."""
    n_tcp = np.asarray(cfg.board_normal_tcp, float)
    n_tcp /= np.linalg.norm(n_tcp)
    out = []
    for _ in range(cfg.poses):
        p = np.asarray(cfg.centre_base_m) + rng.uniform(-cfg.spread_m, cfg.spread_m, 3)
        to_cam = T_base_cam_prior[:3, 3] - p
        # the TCP pointing down (z_tcp = -Z_base) with its x towards the camera in plan
        h = np.array([to_cam[0], to_cam[1], 0.0])
        x = h / np.linalg.norm(h)
        z = np.array([0.0, 0.0, -1.0])
        R = np.stack([x, np.cross(z, x), z], axis=1)
        # tilt about a random horizontal axis
        a = rng.uniform(0, 2 * math.pi)
        tilt = G.axis_angle_to_R([math.cos(a), math.sin(a), 0.0], math.radians(rng.uniform(0, cfg.tilt_deg)))
        out.append(G.make_T(tilt @ R, p))
    return out


def solve(T_base_tcp: list[np.ndarray], T_cam_board: list[np.ndarray]) -> tuple[np.ndarray, float, float]:
    """Eye-to-hand AX = XB: T_base_cam, and the RMS spread (mm, deg) of the board's place on the gripper."""
    import cv2

    T_tcp_base = [G.invert(T) for T in T_base_tcp]
    R_c2b, t_c2b = cv2.calibrateHandEye([T[:3, :3] for T in T_tcp_base], [T[:3, 3] for T in T_tcp_base],
                                        [T[:3, :3] for T in T_cam_board], [T[:3, 3] for T in T_cam_board],
                                        method=cv2.CALIB_HAND_EYE_PARK)
    T_base_cam = G.make_T(R_c2b, np.ravel(t_c2b))
    mounts = np.asarray([G.invert(Tt) @ T_base_cam @ Tb for Tt, Tb in zip(T_base_tcp, T_cam_board)])
    t_mean = mounts[:, :3, 3].mean(axis=0)
    res_mm = 1000 * float(np.sqrt(np.mean(np.sum((mounts[:, :3, 3] - t_mean) ** 2, axis=1))))
    R_mean = mean_pose(mounts)[:3, :3]
    res_deg = math.degrees(float(np.sqrt(np.mean(G.rotation_distance(mounts[:, :3, :3], R_mean) ** 2))))
    return T_base_cam, res_mm, res_deg


def calibrate(cell, T_base_cam_prior: np.ndarray, cfg: CalibrationConfig | None = None, seed: int = 0,
              progress: bool = True) -> Calibration:
    """Move the robot of ``cell`` (any ``hardware.ExecutionCell``) through the views and solve. The force watch
    guards every motion: a contact stops the run."""
    from tqdm import tqdm

    from pipeline.errors import UserError
    from pipeline.io.recording import CameraInfo
    from pipeline.reproduction.motion import COLLISION, OK, Servo
    from pipeline.reproduction.safety import ForceMonitor

    cfg = cfg or CalibrationConfig()
    robot = cell.robot
    K = CameraInfo.from_json(cell.camera_json()).K
    monitor = ForceMonitor(robot, clock=lambda: cell.t_s)
    monitor.rebase("calibrate")
    servo = Servo(robot, monitor)
    T_tcp, T_board, skipped = [], [], []
    rng = np.random.default_rng(seed)
    for k, T in enumerate(tqdm(plan_views(cfg, np.asarray(T_base_cam_prior, float), rng), desc="calibrate",
                               unit="view", disable=not progress)):
        status = servo.joint_move(T)
        if status == COLLISION:
            raise UserError(f"calibration stopped: a contact of {monitor.last_delta_n:.1f} N moving to view {k + 1}")
        if status != OK:
            skipped.append(f"view {k + 1}: {status}")
            continue
        servo.hold(cfg.settle_s)
        frame = cell.render()
        T_cb, n = board_pose(frame.rgb, K, cfg.min_markers, frame.depth_m if cfg.use_depth else None)
        if T_cb is None:
            skipped.append(f"view {k + 1}: {n} markers seen")
            continue
        T_tcp.append(robot.fk())
        T_board.append(T_cb)
    servo.joint_move(robot.fk(robot.q_home))
    if len(T_tcp) < 3:
        raise UserError(f"calibration needs at least 3 board views, got {len(T_tcp)} ({'; '.join(skipped)})")
    T_base_cam, res_mm, res_deg = solve(T_tcp, T_board)
    return Calibration(T_base_cam, len(T_tcp), res_mm, res_deg, skipped)


# --------------------------------------------------------------------------- the command
# A camera placed by hand and measured with a tape: the prior a calibration starts from in simulation (the board
# must merely be turned towards the camera), drawn per axis.
PRIOR_SIGMA_M, PRIOR_SIGMA_DEG = 0.02, 2.0


def table_correction(points_base: np.ndarray, table_z_m: float = 0.0, band_m: float = 0.03,
                     inlier_m: float = 0.002, min_points: int = 2000,
                     max_tilt_deg: float = 3.0) -> tuple[np.ndarray | None, dict]:
    """The correction (4, 4, base frame) that puts the table a camera sees back where the robot stands on it.

    The robot is mounted on the table: its top is the plane z = ``table_z_m`` of the base. A calibration error
    tilts and lifts the table as the camera, told that calibration, sees it. The table is found among
    ``points_base`` (n, 3: the camera's points placed with the calibration) within ``band_m`` of that plane by
    Open3D's RANSAC (``inlier_m``), its inliers refitted by least squares; the correction turns the fitted plane
    level about the inliers' centroid and moves it onto z = ``table_z_m``. It removes the calibration's tilt and
    height error, not a turn about the vertical nor a horizontal shift (the table looks the same under both).
    Returns (None, why) with fewer than ``min_points`` table points or a tilt above ``max_tilt_deg`` (not a
    calibration's error: another surface, or no table in view). Pinned by
    tests/reproduction/test_calibrate.py::test_the_table_seen_with_a_tilted_calibration_is_levelled_back."""
    import open3d as o3d

    P = np.asarray(points_base, float).reshape(-1, 3)
    P = P[np.abs(P[:, 2] - table_z_m) < band_m]
    if len(P) < min_points:
        return None, {"reason": f"{len(P)} points near the table plane (< {min_points})"}
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    o3d.utility.random.seed(0)
    _, idx = pcd.segment_plane(distance_threshold=inlier_m, ransac_n=3, num_iterations=200)
    Q = P[np.asarray(idx, int)]
    if len(Q) < min_points:
        return None, {"reason": f"{len(Q)} points on the table plane (< {min_points})"}
    c = Q.mean(axis=0)
    n = np.linalg.svd(Q - c, full_matrices=False)[2][-1]
    n = n if n[2] > 0 else -n
    tilt = math.acos(float(np.clip(n[2], -1.0, 1.0)))
    if math.degrees(tilt) > max_tilt_deg:
        return None, {"reason": f"the plane found is {math.degrees(tilt):.1f}° off level (> {max_tilt_deg:g}°)"}
    axis = np.cross(n, [0.0, 0.0, 1.0])
    R = np.eye(3) if tilt < 1e-12 else G.axis_angle_to_R(axis / np.linalg.norm(axis), tilt)
    T = G.make_T(R, np.array([c[0], c[1], table_z_m]) - R @ c)
    return T, {"tilt_deg": round(math.degrees(tilt), 3), "height_mm": round(1000 * (float(c[2]) - table_z_m), 2),
               "points": int(len(Q))}


def run_calibrate(out, seed: int = 0, camera: str = "default", poses: int | None = None, robot: str = "sim",
                  camera_json=None, force: bool = False, progress: bool = True) -> dict:
    """``python cli.py calibrate``: ``out/camera.json`` with the solved T_base_cam and ``out/calibration.json``.

    ``robot="sim"``: the simulated cell with the ``camera`` preset and the board on its gripper; the prior is the
    true pose off by a tape measure's error (``PRIOR_SIGMA_M``, ``PRIOR_SIGMA_DEG``), and the result is scored
    against the true pose (``error_mm``, ``error_deg``). ``robot="ur:HOST"``: the real cell, the prior from
    ``camera_json`` (intrinsics and a rough T_base_cam), no error (there is no truth to score against)."""
    import dataclasses
    import json
    from pathlib import Path

    from pipeline.errors import UserError
    from pipeline.io.atomic import atomic_dir

    cfg = CalibrationConfig() if poses is None else dataclasses.replace(CalibrationConfig(), poses=int(poses))
    if cfg.poses < 3:
        raise UserError(f"--poses must be at least 3, got {cfg.poses}")
    rng = np.random.default_rng([seed, 71])
    if robot == "sim":
        from pipeline.sim.camera import camera_preset
        from pipeline.sim.cell import Cell, CellConfig
        from pipeline.sim.marker import mount_board

        cell = Cell(CellConfig(camera=camera_preset(camera), seed=seed))
        mount_board(cell)
        cell.step(10)
        T_true = np.asarray(cell.true_camera_json()["T_base_cam"], float)
        axis = rng.normal(size=3)
        dR = G.axis_angle_to_R(axis / np.linalg.norm(axis), math.radians(rng.normal(0, PRIOR_SIGMA_DEG)))
        prior = T_true @ G.make_T(dR, rng.normal(0, PRIOR_SIGMA_M, 3))
    else:
        from pipeline.reproduction.ur import connect

        if camera_json is None:
            raise UserError("--robot ur:HOST needs --camera-json FILE: the camera's intrinsics and a rough T_base_cam")
        cell = connect(robot, Path(camera_json))
        T_true, prior = None, np.asarray(cell.camera_json()["T_base_cam"], float)
    try:
        cal = calibrate(cell, prior, cfg, seed=seed, progress=progress)
        cam = {**cell.camera_json(), "T_base_cam": cal.T_base_cam.tolist()}
    finally:
        cell.close()
    result = {**cal.to_json(), "seed": seed, "robot": robot, "camera": camera if robot == "sim" else str(camera_json),
              "prior_off_mm": round(1000 * float(np.linalg.norm(prior[:3, 3] - cal.T_base_cam[:3, 3])), 2)}
    if T_true is not None:  # scoring only: the simulator's truth never reaches the solution
        result["error_mm"] = round(1000 * float(np.linalg.norm(cal.T_base_cam[:3, 3] - T_true[:3, 3])), 3)
        result["error_deg"] = round(math.degrees(float(G.rotation_distance(cal.T_base_cam[:3, :3],
                                                                             T_true[:3, :3]))), 4)
    with atomic_dir(Path(out), force=force) as tmp:
        (tmp / "camera.json").write_text(json.dumps(cam, indent=1))
        (tmp / "calibration.json").write_text(json.dumps(result, indent=1))
    return result
