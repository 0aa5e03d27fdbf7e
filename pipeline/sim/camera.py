"""Static pinhole RGB-D camera rendered by PyBullet (Azure-Kinect-like), OpenCV conventions.

    >>> from pipeline.sim.camera import CameraConfig, render
    >>> cfg = CameraConfig(width=160, height=120, fx=150, fy=150, depth_noise=False)
    >>> frame = render(client, cfg)              # RGBDFrame: rgb (120,160,3) u8, depth_m f32, seg i32
    >>> json.dumps(cfg.to_json_dict())           # the recording's camera.json (DESIGN.md)

Frames: ``T_world_cam`` is the camera pose in the world with the OpenCV axes (x right, y down,
z forward); pixel (u, v) = (column, row) with (0, 0) the *centre* of the top-left pixel, as in
``pipeline.geometry.project``. OpenGL (y up, z backward, pixel corners at integers) is used only
inside :func:`view_matrix` and :func:`projection_matrix`.

Depth is metric z-depth (along the optical axis), 0 where invalid. The optional noise model
imitates a time-of-flight sensor (see :func:`add_depth_noise`). Renderer: PyBullet's EGL plugin
(GPU or Mesa software), else the CPU TinyRenderer (with a one-line warning, once per process).
EGL must be loaded before bodies are created: :func:`setup_renderer` right after ``p.connect``;
:func:`disconnect` to close a client.
"""

from __future__ import annotations

import contextlib
import os
import pkgutil
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike

from pipeline import geometry as G

RENDERERS = ("auto", "egl", "tiny")
DEPTH_SCALE_M = 0.0001  # metres per unit of the 16-bit depth PNG: 0.1 mm, so 6.5535 m at most
# Default view: in front of the table, a little to the side and above, like a person's eyes at the
# bench; 0.95 m from the centre of the work area, which it sees whole.
DEFAULT_EYE = (1.22, 0.28, 0.58)
DEFAULT_TARGET = (0.52, 0.0, 0.0)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (4, 4) of a camera at ``eye`` looking at ``target``, OpenCV axes, image up ≈ ``up``."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    return G.make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)


@dataclass
class CameraConfig:
    """Intrinsics (pixels), pose and sensor model. ``cx``/``cy`` default to the image centre."""

    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    cx: float | None = None  # (width - 1) / 2 when None
    cy: float | None = None
    T_world_cam: np.ndarray = field(default_factory=lambda: look_at(DEFAULT_EYE, DEFAULT_TARGET))
    # Clipping planes, m. EGL on Mesa has a 16-bit depth buffer: near = 0.2 keeps its steps below
    # 0.1 mm at 1.2 m (near = 0.05 gave 0.4 mm). A pixel that hits nothing before far reads 0.
    near: float = 0.2
    far: float = 3.5
    depth_noise: bool = True
    fps: float = 30.0
    renderer: str = "auto"  # "auto": EGL where its plugin loads, else TinyRenderer; "egl"; "tiny"
    noise_sigma0_m: float = 0.0012  # axial σ(z) = σ0 + k (z - 0.4 m)² (Nguyen et al. 2012)
    noise_k_per_m: float = 0.0019
    quantum_m: float = 0.001  # the sensor reports whole millimetres
    edge_jump_m: float = 0.02  # a neighbour this much nearer or further → invalid (flying pixel)

    def __post_init__(self) -> None:
        self.cx = (self.width - 1) / 2 if self.cx is None else float(self.cx)
        self.cy = (self.height - 1) / 2 if self.cy is None else float(self.cy)
        self.T_world_cam = np.asarray(self.T_world_cam, float)
        if self.T_world_cam.shape != (4, 4):
            raise ValueError(f"T_world_cam must be 4x4, got shape {self.T_world_cam.shape}")
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer {self.renderer!r} is not one of {', '.join(RENDERERS)}")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")
        if self.far > 65535 * DEPTH_SCALE_M:
            raise ValueError(f"far={self.far} m does not fit the 16-bit depth PNG ({65535 * DEPTH_SCALE_M} m)")
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ValueError("width, height, fx, fy must be positive")

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix (3, 3)."""
        return G.intrinsics_matrix(self.fx, self.fy, self.cx, self.cy)

    def to_json_dict(self, T_world_base: ArrayLike | None = None) -> dict:
        """The ``camera.json`` fields of DESIGN.md; ``T_base_cam`` = camera pose in the robot base frame.

        ``depth_scale``: metres per unit of the 16-bit depth PNG (0.0001: units of 0.1 mm).
        """
        T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, float)
        return {
            "fx": float(self.fx), "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
            "width": int(self.width), "height": int(self.height), "depth_scale": DEPTH_SCALE_M,
            "T_base_cam": (G.invert(T_world_base) @ self.T_world_cam).tolist(), "fps": float(self.fps),
        }


@dataclass(frozen=True)
class CameraPreset:
    """A camera a user may have: native resolution and focal length (px), and where it stands."""

    width: int
    height: int
    fx: float
    fy: float
    eye: tuple[float, float, float]
    target: tuple[float, float, float] = DEFAULT_TARGET
    cx: float | None = None  # None: the image centre
    cy: float | None = None
    what: str = ""


def _eye(distance_m: float, elevation_deg: float) -> tuple[float, float, float]:
    """An eye on the default camera's bearing from the target, at this distance and elevation above the table."""
    az = np.asarray(DEFAULT_EYE[:2]) - np.asarray(DEFAULT_TARGET[:2])
    az /= np.linalg.norm(az)
    h, e = distance_m * np.cos(np.radians(elevation_deg)), distance_m * np.sin(np.radians(elevation_deg))
    return (float(DEFAULT_TARGET[0] + h * az[0]), float(DEFAULT_TARGET[1] + h * az[1]), float(e))


CAMERAS: dict[str, CameraPreset] = {
    "default": CameraPreset(640, 480, 600.0, 600.0, DEFAULT_EYE,
                            what="0.95 m from the work area's centre, 38° above the table"),
    # a wider lens (64.6° across, RealSense-like) so that it still sees the whole work area from closer
    "close_steep": CameraPreset(640, 480, 505.0, 505.0, _eye(0.80, 52.0),
                                what="0.80 m, 52° above the table, 64.6° field of view (parts seen more from above)"),
    "far_flat": CameraPreset(640, 480, 600.0, 600.0, _eye(1.15, 28.0),
                             what="1.15 m, 28° above the table (parts smaller, more of them behind others)"),
    # Azure Kinect colour camera in its 1280x720 mode (about 90° x 59° field of view); its principal point a
    # few pixels off the image centre, as a factory calibration reports
    "kinect_720p": CameraPreset(1280, 720, 608.0, 607.5, _eye(1.00, 40.0), cx=636.9, cy=367.4,
                                what="1280x720, Azure-Kinect-like intrinsics, 1.00 m, 40° above the table"),
}


def camera_preset(name: str, **kw) -> CameraConfig:
    """The CameraConfig of a preset (CAMERAS); ``kw`` sets the sensor-model fields (depth_noise, fps, ...). Raises
    ValueError with the valid names for an unknown one."""
    if name not in CAMERAS:
        raise ValueError(f"unknown camera {name!r}; valid: {', '.join(CAMERAS)}")
    c = CAMERAS[name]
    return CameraConfig(width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy,
                        T_world_cam=look_at(c.eye, c.target), **kw)


@dataclass
class RGBDFrame:
    """One rendered frame: rgb (H, W, 3) uint8, depth_m (H, W) float32 z-depth (0 = invalid),
    seg (H, W) int32 PyBullet body unique id per pixel (-1 = nothing)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray


def view_matrix(T_world_cam: ArrayLike) -> list[float]:
    """PyBullet view matrix (16, column-major) of an OpenCV camera pose: flip y and z to OpenGL."""
    T_gl_world = np.diag([1.0, -1.0, -1.0, 1.0]) @ G.invert(T_world_cam)
    return T_gl_world.T.reshape(-1).tolist()


def projection_matrix(cfg: CameraConfig, gl_offset_px: tuple[float, float] = (0.5, 0.5)) -> list[float]:
    """OpenGL projection (16, column-major) reproducing the pinhole K.

    ``gl_offset_px``: where the renderer samples OpenCV pixel (0, 0), in its own pixel units.
    OpenGL samples pixel centres, at half-integers: (0.5, 0.5). TinyRenderer samples at integer
    corners of its bottom-up raster, which is (0, 1) top-down (measured with step edges, see
    tests/sim/test_camera.py). Rows go top-down in PyBullet's images: the sign of entry (1, 2).
    """
    w, h, n, f = cfg.width, cfg.height, cfg.near, cfg.far
    ou, ov = gl_offset_px
    P = np.array([
        [2 * cfg.fx / w, 0.0, 1.0 - 2 * (cfg.cx + ou) / w, 0.0],
        [0.0, 2 * cfg.fy / h, 2 * (cfg.cy + ov) / h - 1.0, 0.0],
        [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.T.reshape(-1).tolist()


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer values in [0, 1] → metric z-depth; the far plane (nothing hit) → 0."""
    z = far * near / (far - (far - near) * buffer.astype(np.float64))
    return np.where(buffer >= 1.0 - 1e-7, 0.0, z).astype(np.float32)


def add_depth_noise(depth_m: np.ndarray, cfg: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Time-of-flight-like sensor model on a clean z-depth image (H, W) → noisy copy.

    1. Flying pixels: a pixel with a 4-neighbour more than ``edge_jump_m`` nearer or further
       (a depth edge) reads 0, as a ToF sensor's validity filter does.
    2. Axial noise, Gaussian with σ(z) = σ0 + k (z − 0.4)² (Nguyen, Izadi, Lovell 2012, Kinect;
       ≈ 1.7 mm at 0.9 m, comparable to the Azure Kinect's specified random error).
    3. Quantisation to ``quantum_m`` (whole millimetres).
    """
    # float32 throughout (half the memory traffic of float64; sub-micrometre rounding against 1 mm quanta)
    z = np.asarray(depth_m, dtype=np.float32)
    valid = z > 0
    # 4-neighbour depth edges (and edges against invalid pixels), from the differences along each axis
    dv = np.abs(np.diff(z, axis=0)) > cfg.edge_jump_m
    du = np.abs(np.diff(z, axis=1)) > cfg.edge_jump_m
    jump = ~valid.copy()
    jump[1:] |= dv | ~valid[:-1]
    jump[:-1] |= dv | ~valid[1:]
    jump[:, 1:] |= du | ~valid[:, :-1]
    jump[:, :-1] |= du | ~valid[:, 1:]
    valid &= ~jump
    sigma = np.float32(cfg.noise_sigma0_m) + np.float32(cfg.noise_k_per_m) * (z - np.float32(0.4)) ** 2
    noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * sigma
    q = np.float32(cfg.quantum_m)
    noisy = np.round(noisy / q) * q
    return np.where(valid & (noisy > 0), noisy, np.float32(0.0))


# --------------------------------------------------------------------------- renderer selection
_renderer_by_client: dict[int, int] = {}
_TINY_OFFSET_PX = (0.0, 1.0)  # see projection_matrix
_warned_tiny = False


@contextlib.contextmanager
def _quiet_c_output(log: list[str] | None = None):
    """Silence (or collect into ``log``) what C code prints on file descriptors 1 and 2: the EGL
    plugin reports its GL strings there, which would garble progress bars."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            if log is not None:
                tmp.seek(0)
                log.append(tmp.read().decode(errors="replace"))


def setup_renderer(client: int, cfg: CameraConfig) -> int:
    """Choose (and for EGL load) the renderer of ``client``; returns the PyBullet renderer flag.

    Call it right after ``p.connect``: the EGL plugin only draws bodies created after it was
    loaded. "auto" takes EGL whenever the plugin loads (on a GPU, or on Mesa's llvmpipe, which is
    still ~2x faster than TinyRenderer at 640x480 here) and warns once when it falls back.
    """
    global _warned_tiny
    flag = p.ER_TINY_RENDERER
    if cfg.renderer != "tiny":
        if p.getNumBodies(physicsClientId=client) > 0:
            raise RuntimeError("camera: set up the EGL renderer before creating bodies "
                               "(call camera.setup_renderer right after p.connect)")
        loader = pkgutil.get_loader("eglRenderer")
        log: list[str] = []
        plugin = -1
        if loader is not None:
            with _quiet_c_output(log):
                plugin = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=client)
        if plugin >= 0:
            flag = p.ER_BULLET_HARDWARE_OPENGL
        elif cfg.renderer == "egl":
            raise RuntimeError(f"camera: renderer='egl' but PyBullet's EGL plugin does not load: {''.join(log)!r}")
        elif not _warned_tiny:
            print("WARNING camera: PyBullet's EGL plugin does not load; rendering with the (slower) TinyRenderer",
                  file=sys.stderr)
            _warned_tiny = True
    _renderer_by_client[client] = flag
    return flag


def renderer_name(client: int) -> str:
    """Which renderer a client uses, for logs: "egl" or "tiny"."""
    return "egl" if _renderer_by_client.get(client) == p.ER_BULLET_HARDWARE_OPENGL else "tiny"


def disconnect(client: int) -> None:
    """Disconnect a client quietly (the EGL plugin prints on teardown) and forget its renderer
    (PyBullet reuses client ids, and a new client has no plugin loaded)."""
    _renderer_by_client.pop(client, None)
    with _quiet_c_output():
        p.disconnect(physicsClientId=client)


DEFAULT_LIGHT_DIRECTION = (-0.4, 0.3, 1.0)  # towards the light, world frame


def render(client: int, cfg: CameraConfig, rng: np.random.Generator | None = None,
           light_direction: ArrayLike | None = None, shadow: bool = True) -> RGBDFrame:
    """Render the world of ``client`` from ``cfg.T_world_cam``.

    ``light_direction`` (3,): direction towards the light in the world (default
    :data:`DEFAULT_LIGHT_DIRECTION`). It is the only light setting the EGL renderer honours
    (measured: lightColor, lightAmbientCoeff, lightDiffuseCoeff, lightSpecularCoeff change
    nothing there), so colour and intensity are left to the caller's image processing.
    ``shadow=False`` skips the shadow pass, which costs ~20 ms on Mesa's EGL whatever the image
    size (masks-only renders do not need it).

    With ``cfg.depth_noise`` an ``rng`` is required, so that noise is reproducible from a seed.
    The renderer is the one chosen for the client by :func:`setup_renderer` (on the first call if
    it was not set up; ``cfg.renderer`` counts only then).
    """
    if cfg.depth_noise and rng is None:
        raise ValueError("render: depth_noise=True needs an rng (np.random.Generator) for reproducible noise")
    flag = _renderer_by_client.get(client)
    if flag is None:
        flag = setup_renderer(client, cfg)
    light = [float(v) for v in (DEFAULT_LIGHT_DIRECTION if light_direction is None else light_direction)]
    quiet = flag == p.ER_BULLET_HARDWARE_OPENGL  # the EGL plugin prints its vendor string now and then
    with _quiet_c_output() if quiet else contextlib.nullcontext():
        _, _, rgba, depth_buf, seg = p.getCameraImage(
            cfg.width, cfg.height, view_matrix(cfg.T_world_cam),
            projection_matrix(cfg, (0.5, 0.5) if quiet else _TINY_OFFSET_PX),
            lightDirection=light, shadow=int(shadow), renderer=flag, physicsClientId=client)
    shape = (cfg.height, cfg.width)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(shape + (4,))[..., :3].copy()
    depth = linearize_depth(np.asarray(depth_buf, dtype=np.float32).reshape(shape), cfg.near, cfg.far)
    if cfg.depth_noise:
        depth = add_depth_noise(depth, cfg, rng)
    return RGBDFrame(rgb=rgb, depth_m=depth, seg=np.asarray(seg, dtype=np.int32).reshape(shape))
