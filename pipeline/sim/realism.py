"""The real cell's imperfections in one config: what ``execute`` and ``record`` simulate unless ``--ideal-cell``.

    >>> real = RealCell()                                  # the default: calibration error + a real F/T sensor
    >>> E = real.calibration.draw(seed=7)                  # 4x4: believed camera pose = E · true camera pose
    >>> RealCell.ideal()                                   # the old, perfect cell

- **Calibration** (``CalibrationError``): ``camera.json`` holds the camera pose a hand–eye calibration found, not
  the simulator's. A calibration solved from views of a board shown over the work area gets the work area about
  right and the camera's own position less so (a small turn about the work area moves the camera centre, 0.9 m
  away, by 16 mm per degree). So the error is drawn as a turn of up to ``max_rotation_deg`` about a uniformly
  random axis through ``pivot_base_m`` (the centre of the work area, where ``calibrate`` shows its board) and a
  shift of up to ``max_shift_mm`` there, both magnitudes uniform, directions uniform on the sphere. A point of
  the work area is then seen up to ``max_shift_mm`` + ``max_rotation_deg`` × its distance from the pivot off.
  The defaults (5 mm, 1°) are a rough calibration, 6 and 13 times what ``calibrate`` achieves here (0.84 mm at
  the camera centre, 0.076°); ``pivot_base_m=None`` turns about the camera centre instead (the stricter reading).
  The simulator renders from the true pose; only what the pipeline is told is wrong.
- **Wrist F/T** (``ft``): the sensor model of ``pipeline/sim/ft_sensor.py`` (noise, a drifting zero, the tool's
  weight and inertia, saturation), seeded per cell.
- **Image** (``ImageModel``): what a real RGB-D camera does to the rendered frame that a renderer does not. A
  time-of-flight pixel is invalid when too little of its own light comes back: on dark surfaces (the gripper's
  black fingers and palm, a dark part) a share of the depth pixels is missing, the more the darker (the rendered
  colour's brightest channel stands in for the surface's reflectance). The colour camera's auto-exposure drifts
  (a gain of up to ±``exposure_gain`` that changes over ``exposure_period_s``) and every pixel has sensor noise.
  Not modelled: specular dropout on shiny metal (the CAD parts are matte here), motion blur.
- Always on, ideal cell or not: the UR5's own protective stop (``RobotConfig.protective_stop``) and the depth
  camera's flying pixels and noise (``CameraConfig.depth_noise``).

Every drawn value is a function of the cell's seed, so a case is the same cell whenever it runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from pipeline import geometry as G
from pipeline.sim.ft_sensor import FTSensorConfig

WORK_AREA_CENTRE_M = (0.55, 0.08, 0.25)  # where calibrate shows its board (CalibrationConfig.centre_base_m)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class CalibrationError:
    max_shift_mm: float = 5.0
    max_rotation_deg: float = 1.0
    pivot_base_m: tuple[float, float, float] | None = WORK_AREA_CENTRE_M  # None: about the camera centre

    def __post_init__(self) -> None:
        if self.max_shift_mm < 0 or self.max_rotation_deg < 0:
            raise ValueError("calibration error bounds must be >= 0")

    def draw(self, seed: int, T_base_cam: np.ndarray | None = None) -> np.ndarray:
        """The error E (4, 4) in the base frame for the cell of ``seed``: believed T_base_cam = E · true T_base_cam.
        ``T_base_cam`` (the true pose) is needed only to turn about the camera centre (``pivot_base_m=None``)."""
        rng = np.random.default_rng([int(seed), 5150])
        angle = math.radians(self.max_rotation_deg) * rng.uniform()
        R = G.axis_angle_to_R(_unit(rng), angle)
        shift = 1e-3 * self.max_shift_mm * rng.uniform() * _unit(rng)
        if self.pivot_base_m is None:
            if T_base_cam is None:
                raise ValueError("a turn about the camera centre needs the true T_base_cam")
            pivot = np.asarray(T_base_cam, float)[:3, 3]
        else:
            pivot = np.asarray(self.pivot_base_m, float)
        return G.make_T(R, pivot - R @ pivot + shift)


@dataclass(frozen=True)
class ImageModel:
    """The real camera's image imperfections (module docstring), applied to each rendered frame.

    Depth dropout: a pixel of reflectance r (0-1) is invalid with probability ``dark_dropout`` · (1 − r / ``dark_r``)
    below ``dark_r``, never above it (the fingers, 0.15 bright: about half their pixels; the table, the parts: none).
    Colour: gain 1 + ``exposure_gain`` · sin(2π t / ``exposure_period_s`` + φ) (φ from the seed), then Gaussian
    noise of ``colour_noise`` levels per channel, rounded and clipped to 8 bits."""

    dark_r: float = 0.3
    dark_dropout: float = 0.8
    exposure_gain: float = 0.12
    exposure_period_s: float = 6.0
    colour_noise: float = 2.0

    def __post_init__(self) -> None:
        if not (0 < self.dark_r <= 1 and 0 <= self.dark_dropout <= 1 and 0 <= self.exposure_gain < 1
                and self.exposure_period_s > 0 and self.colour_noise >= 0):
            raise ValueError("image model: need 0 < dark_r <= 1, 0 <= dark_dropout <= 1, 0 <= exposure_gain < 1, "
                             "exposure_period_s > 0, colour_noise >= 0")

    def apply(self, rgb: np.ndarray, depth_m: np.ndarray, t_s: float, seed: int,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth_m) as the real camera gives them at time ``t_s`` of the cell of ``seed``; new arrays."""
        r = rgb.max(axis=2).astype(np.float32) / np.float32(255.0)
        p_drop = np.float32(self.dark_dropout) * np.clip(1.0 - r / np.float32(self.dark_r), 0.0, 1.0)
        depth = np.where(rng.random(depth_m.shape, dtype=np.float32) < p_drop, np.float32(0.0), depth_m)
        phase = 2 * math.pi * np.random.default_rng([int(seed), 6061]).uniform()
        gain = 1.0 + self.exposure_gain * math.sin(2 * math.pi * t_s / self.exposure_period_s + phase)
        noisy = rgb.astype(np.float32) * np.float32(gain)
        if self.colour_noise > 0:
            noisy += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(self.colour_noise)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8), depth.astype(np.float32, copy=False)


@dataclass(frozen=True)
class RealCell:
    """The imperfections a simulated cell has; ``None`` for one of them is its ideal."""

    calibration: CalibrationError | None = field(default_factory=CalibrationError)
    ft: FTSensorConfig | None = field(default_factory=FTSensorConfig)
    image: ImageModel | None = field(default_factory=ImageModel)

    @classmethod
    def ideal(cls) -> RealCell:
        """The perfect cell: the true camera pose in camera.json, the exact contact force at the wrist, the rendered
        image as it is."""
        return cls(calibration=None, ft=None, image=None)

    @property
    def is_ideal(self) -> bool:
        return self.calibration is None and self.ft is None and self.image is None

    def ft_model(self, seed: int) -> FTSensorConfig | None:
        return None if self.ft is None else dataclasses.replace(self.ft, seed=int(seed))

    def calibration_error(self, seed: int, T_base_cam: np.ndarray) -> np.ndarray | None:
        return None if self.calibration is None else self.calibration.draw(seed, T_base_cam)

    def to_json(self) -> dict:
        return {"ideal": self.is_ideal,
                "calibration": None if self.calibration is None else dataclasses.asdict(self.calibration),
                "ft": None if self.ft is None else {k: v for k, v in dataclasses.asdict(self.ft).items()
                                                    if k != "seed"},
                "image": None if self.image is None else dataclasses.asdict(self.image)}


def calibration_error_size(T_believed: np.ndarray, T_true: np.ndarray,
                           at_base_m: tuple[float, float, float] = WORK_AREA_CENTRE_M) -> dict:
    """How wrong a believed camera pose is (scoring only): the camera centre's error (mm), the rotation's (°), and
    how far a point at ``at_base_m`` (the work area's centre) is seen off (mm)."""
    Tb, Tt = np.asarray(T_believed, float), np.asarray(T_true, float)
    p = np.asarray(at_base_m, float)
    seen = Tb @ G.invert(Tt) @ np.append(p, 1.0)
    return {"camera_centre_mm": round(1000 * float(np.linalg.norm(Tb[:3, 3] - Tt[:3, 3])), 2),
            "rotation_deg": round(math.degrees(float(G.rotation_distance(Tb[:3, :3], Tt[:3, :3]))), 3),
            "work_area_mm": round(1000 * float(np.linalg.norm(seen[:3] - p)), 2)}
