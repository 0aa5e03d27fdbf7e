"""The simulated workcell: floor, table, UR5 + gripper at the world origin, static RGB-D camera.

    >>> from pipeline.sim.cell import Cell, CellConfig
    >>> with Cell(CellConfig(with_robot=False)) as cell:       # the demonstrator's cell
    ...     cell.add_part("gear0", G.make_T(np.eye(3), [0.5, 0.1, 0.0]))
    ...     cell.add_frame_hook(lambda c: frames.append(c.render()))  # every 1/30 s of sim time
    ...     cell.step_seconds(2.0)

Layout (world frame = robot base frame, z up, metres)::

          y ↑        table top at z = 0, x ∈ [-0.35, 1.05], y ∈ [-0.6, 0.6]
            │   ┌───────────────┐
     robot ●┼───│   work area   │ x ∈ [0.30, 0.75], y ∈ [-0.40, 0.40]
            │   └───────────────┘               camera ◣ in front, at (1.22, 0.28, 0.58)
            └────────────────────→ x

Time: physics at ``physics_hz`` (240 Hz), robot targets at ``robot.control_hz`` (240 Hz), camera
hooks at ``camera.fps`` (30 Hz), all integer ratios of the physics rate so they never drift.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.product import check_part, load_assembly
from pipeline.sim import camera as cam
from pipeline.sim.bullet import get_base_T, load_urdf_at
from pipeline.sim.camera import CameraConfig, RGBDFrame
from pipeline.sim.realism import ImageModel
from pipeline.sim.robot import RobotConfig, UR5Robot


@dataclass
class CellConfig:
    """Everything that defines the cell; the defaults are the pipeline's."""

    physics_hz: float = 240.0
    # 50, not 20: with 20 the pads sink 0.8 mm into a part at 40 N and the fingers end up to 2.4 mm
    # apart from symmetric, so a part shifts 1-2 mm in the hand on lifting; with 50 the grip is
    # centred and the part moves < 0.05 mm (measured, gear0/gear1/shaft1). The cost is ~4 % per step.
    solver_iterations: int = 50
    gravity_m_s2: float = 9.81
    with_robot: bool = True  # False for the human demonstration (no robot in the scene)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    table_x_m: tuple[float, float] = (-0.35, 1.05)
    table_y_m: tuple[float, float] = (-0.6, 0.6)
    table_height_m: float = 0.75  # the floor lies this far below the table top
    # PyBullet multiplies the two frictions of a contact: 1.0 here gives a part (0.3) 0.3 on the table.
    table_friction: float = 1.0
    table_rgba: tuple[float, float, float, float] = (0.76, 0.70, 0.60, 1.0)
    floor_rgba: tuple[float, float, float, float] = (0.35, 0.35, 0.38, 1.0)
    work_area_x_m: tuple[float, float] = (0.30, 0.75)
    work_area_y_m: tuple[float, float] = (-0.40, 0.40)
    seed: int = 0  # seeds the camera's depth noise
    # the calibration's error E (4, 4, base frame; pipeline/sim/realism.py): camera.json holds E · the true pose,
    # the renderer uses the true one; None: a perfect calibration
    calibration_error: np.ndarray | None = None
    # the real camera's image imperfections (dark-surface depth dropout, exposure drift, colour noise;
    # pipeline/sim/realism.py), drawn from the seed; None: the rendered frame as it is
    image: ImageModel | None = None
    gui: bool = False

    def __post_init__(self) -> None:
        ratio = lambda rate: self.physics_hz / rate  # noqa: E731
        for name, rate in (("camera.fps", self.camera.fps), ("robot.control_hz", self.robot.control_hz)):
            if rate <= 0 or abs(ratio(rate) - round(ratio(rate))) > 1e-9:
                raise ValueError(f"{name}={rate:g} must divide physics_hz={self.physics_hz:g}")
        if self.table_height_m <= 0:
            raise ValueError(f"table_height_m must be positive, got {self.table_height_m}")
        if self.calibration_error is not None:
            self.calibration_error = np.asarray(self.calibration_error, float)
            if self.calibration_error.shape != (4, 4):
                raise ValueError(f"calibration_error must be 4x4, got shape {self.calibration_error.shape}")

    def to_json_dict(self) -> dict:
        """The resolved configuration as JSON-ready values (to log and save beside outputs)."""

        def plain(v):
            if isinstance(v, np.ndarray):
                return v.tolist()
            if isinstance(v, Path):
                return str(v)
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [plain(x) for x in v]
            return v

        return plain(dataclasses.asdict(self))


class Cell:
    """A PyBullet world with the workcell in it. Use as a context manager or call :meth:`close`."""

    def __init__(self, cfg: CellConfig | None = None):
        self.cfg = cfg or CellConfig()
        c = self.client = p.connect(p.GUI if self.cfg.gui else p.DIRECT)
        cam.setup_renderer(c, self.cfg.camera)  # before any body: EGL only draws bodies made after it
        p.setGravity(0, 0, -self.cfg.gravity_m_s2, physicsClientId=c)
        p.setTimeStep(1.0 / self.cfg.physics_hz, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=self.cfg.solver_iterations, physicsClientId=c)
        (x0, x1), (y0, y1), h = self.cfg.table_x_m, self.cfg.table_y_m, self.cfg.table_height_m
        # Boxes, not meshes or planes: boxes collide at their true size (no 1 mm margin).
        self.table = self._static_box([(x1 - x0) / 2, (y1 - y0) / 2, h / 2], [(x0 + x1) / 2, (y0 + y1) / 2, -h / 2],
                                      self.cfg.table_rgba, self.cfg.table_friction)
        self.floor = self._static_box([5.0, 5.0, 0.05], [0.0, 0.0, -h - 0.05], self.cfg.floor_rgba, 1.0)
        self.physics_steps = 0
        self._steps_per_frame = int(round(self.cfg.physics_hz / self.cfg.camera.fps))
        self._hooks: list[Callable[[Cell], None]] = []
        self.rng = np.random.default_rng(self.cfg.seed)
        self.bodies: dict[str, int] = {}
        self.robot = UR5Robot(c, self.cfg.robot, step_fn=self.step) if self.cfg.with_robot else None

    def _static_box(self, half, centre, rgba, friction: float) -> int:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client)
        body = p.createMultiBody(0, col, vis, centre, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=self.client)
        return body

    # ------------------------------------------------------------------ bodies
    def add_urdf(self, path: str | Path, T_world_link: np.ndarray, name: str | None = None,
                 fixed: bool = False) -> int:
        """Load a URDF with its base link frame at ``T_world_link`` (4, 4); returns the body id."""
        body = load_urdf_at(path, T_world_link, self.client, fixed=fixed)
        if name is not None:
            self.bodies[name] = body
        return body

    def add_part(self, name: str, T_world_part: np.ndarray, fixed: bool = False) -> int:
        """Add one of the product's parts (assets/cad) by name; ``T_world_part`` is its CAD frame pose."""
        spec = load_assembly().parts[check_part(name)]
        return self.add_urdf(spec.urdf, T_world_part, name=name, fixed=fixed)

    def T_world(self, name: str) -> np.ndarray:
        """World pose (4, 4) of a named body's link frame (simulator ground truth)."""
        return get_base_T(self.bodies[name], self.client)

    def remove(self, name: str) -> None:
        p.removeBody(self.bodies.pop(name), physicsClientId=self.client)

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """Simulated time since the cell was built, s."""
        return self.physics_steps / self.cfg.physics_hz

    @property
    def frame_index(self) -> int:
        """Number of camera periods elapsed (the index of the last frame hook call)."""
        return self.physics_steps // self._steps_per_frame

    def add_frame_hook(self, hook: Callable[[Cell], None]) -> None:
        """Call ``hook(cell)`` every camera period (1/fps of simulated time), during any stepping,
        robot motions included."""
        self._hooks.append(hook)

    def remove_frame_hook(self, hook: Callable[[Cell], None]) -> None:
        self._hooks.remove(hook)

    def step(self, n: int = 1) -> None:
        """Advance physics by ``n`` steps, calling the robot's control hooks whenever a control period ends and the
        frame hooks whenever a camera period ends."""
        robot = getattr(self, "robot", None)
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
            self.physics_steps += 1
            if robot is not None and self.physics_steps % robot.substeps == 0:
                robot.end_of_period()  # the control hooks (the wrist F/T watch), whoever steps the world
            if self.physics_steps % self._steps_per_frame == 0:
                for hook in list(self._hooks):
                    hook(self)

    def step_seconds(self, duration_s: float) -> None:
        self.step(int(round(duration_s * self.cfg.physics_hz)))

    # ------------------------------------------------------------------ camera
    def render(self, rng: np.random.Generator | None = None) -> RGBDFrame:
        """Camera frame now; depth noise (if on) and the image model's draws (``CellConfig.image``) from ``rng``, by
        default the cell's seeded one."""
        rng = rng if rng is not None else self.rng
        frame = cam.render(self.client, self.cfg.camera, rng)
        if self.cfg.image is None:
            return frame
        rgb, depth = self.cfg.image.apply(frame.rgb, frame.depth_m, self.t_s, self.cfg.seed, rng)
        return RGBDFrame(rgb=rgb, depth_m=depth, seg=frame.seg)

    def camera_json(self) -> dict:
        """``camera.json`` of DESIGN.md for this cell as its calibration has it: T_base_cam relative to the robot
        base, off by ``CellConfig.calibration_error`` (what a real cell's pipeline is told)."""
        d = self.true_camera_json()
        if self.cfg.calibration_error is not None:
            d["T_base_cam"] = (self.cfg.calibration_error @ np.asarray(d["T_base_cam"], float)).tolist()
        return d

    def true_camera_json(self) -> dict:
        """``camera.json`` with the simulator's true camera pose (scoring and calibration's own truth only)."""
        return self.cfg.camera.to_json_dict(self.cfg.robot.T_world_base)

    def project_world(self, p_world: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of world points (..., 3) in the cell's camera."""
        return G.project(self.cfg.camera.K, G.transform_points(G.invert(self.cfg.camera.T_world_cam), p_world))

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self.client is not None:
            cam.disconnect(self.client)
            self.client = None

    def __enter__(self) -> Cell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
