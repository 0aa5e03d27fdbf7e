"""RGB-D camera: OpenCV ↔ OpenGL conversion, metric depth, back-projection, noise model, camera.json."""

import json
import math

import numpy as np
import pybullet as p
import pytest
from numpy.testing import assert_allclose

from pipeline import geometry as G
from pipeline.sim import camera as cam
from pipeline.sim.camera import CameraConfig, add_depth_noise, look_at, render
from pipeline.sim.cell import Cell, CellConfig

SMALL = dict(width=160, height=120, fx=150.0, fy=150.0)  # same field of view as 640x480 at fx = 600


@pytest.fixture(params=["auto", "tiny"])  # auto: EGL where its plugin loads (here: Mesa llvmpipe)
def client(request):
    c = p.connect(p.DIRECT)
    cam.setup_renderer(c, CameraConfig(**SMALL, renderer=request.param))
    yield c
    cam.disconnect(c)


def _slab(client, centre, half, rgba=(0.6, 0.5, 0.4, 1.0), quat=(0, 0, 0, 1)) -> int:
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
    return p.createMultiBody(0, -1, vis, centre, quat, physicsClientId=client)


def test_look_at_gives_opencv_axes():
    T = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # looking along -x with z up
    assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-12)  # z forward
    assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # y down
    assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)  # x right
    assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_plane_renders_at_its_distance_and_back_projects_onto_itself(client):
    # A tilted camera 0.9 m above a table-like slab: every valid pixel, back-projected with K and
    # moved to the world with T_world_cam, must lie on the slab's top face (z = 0).
    cfg = CameraConfig(**SMALL, depth_noise=False, T_world_cam=look_at([0.5, 0.3, 0.9], [0.0, 0.0, 0.0]))
    slab = _slab(client, [0, 0, -0.05], [2.0, 2.0, 0.05])
    frame = render(client, cfg)
    valid = frame.seg == slab
    assert valid.mean() > 0.99 and np.all(frame.depth_m[valid] > 0)
    pts_world = G.transform_points(cfg.T_world_cam, G.depth_to_points(cfg.K, frame.depth_m)[valid])
    assert np.max(np.abs(pts_world[:, 2])) < 2e-4  # 0.2 mm: depth-buffer resolution of EGL on Mesa
    # The optical axis hits the target: depth at the principal point is the eye-target distance.
    frontal = CameraConfig(**SMALL, depth_noise=False, T_world_cam=look_at([0, 0, 0.8], [0, 0, 0], up=[0, 1, 0]))
    depth = render(client, frontal).depth_m
    assert_allclose(depth, 0.8, atol=2e-4)


@pytest.mark.parametrize("u_edge, v_edge", [(100.3, 70.3), (100.7, 70.7), (30.2, 20.6)])
def test_pixels_follow_the_pinhole_model(client, u_edge, v_edge):
    # A slab covering x_cam ≥ x_e, y_cam ≥ y_e in a frontal view at 0.9 m: pixel (u, v) is covered
    # exactly when u ≥ u_edge and v ≥ v_edge (pixel centres at integers, as in geometry.project).
    cfg = CameraConfig(**SMALL, depth_noise=False, T_world_cam=look_at([0, 0, 1.0], [0, 0, 0], up=[0, 1, 0]))
    z = 0.9
    corner_cam = np.array([(u_edge - cfg.cx) * z / cfg.fx, (v_edge - cfg.cy) * z / cfg.fy, z])
    centre_world = G.transform_points(cfg.T_world_cam, corner_cam + [1.0, 1.0, 0.0]) - [0, 0, 0.001]
    slab = _slab(client, centre_world.tolist(), [1.0, 1.0, 0.001])
    seg = render(client, cfg).seg == slab
    cols, rows = np.nonzero(seg.any(axis=0))[0], np.nonzero(seg.any(axis=1))[0]
    tol = 0
    assert abs(cols.min() - math.ceil(u_edge)) <= tol and abs(rows.min() - math.ceil(v_edge)) <= tol


def test_segmentation_holds_body_ids_and_rendering_is_deterministic(client):
    cfg = CameraConfig(**SMALL, depth_noise=False, T_world_cam=look_at([0.6, 0.2, 0.6], [0, 0, 0]))
    table = _slab(client, [0, 0, -0.05], [1.0, 1.0, 0.05])
    cube = _slab(client, [0.0, 0.0, 0.03], [0.03, 0.03, 0.03], rgba=(1, 0, 0, 1))
    a, b = render(client, cfg), render(client, cfg)
    assert a.rgb.dtype == np.uint8 and a.rgb.shape == (120, 160, 3)
    assert a.depth_m.dtype == np.float32 and a.seg.dtype == np.int32
    assert {table, cube} <= set(np.unique(a.seg).tolist())
    for x, y in ((a.rgb, b.rgb), (a.depth_m, b.depth_m), (a.seg, b.seg)):
        np.testing.assert_array_equal(x, y)
    vv, uu = np.nonzero(a.seg == cube)  # the cube's pixels surround the projection of its centre
    uv = G.project(cfg.K, G.transform_points(G.invert(cfg.T_world_cam), [0.0, 0.0, 0.03]))
    assert uu.min() < uv[0] < uu.max() and vv.min() < uv[1] < vv.max()
    rng_frames = [render(client, CameraConfig(**{**cfg.__dict__, "depth_noise": True}), np.random.default_rng(7))
                  for _ in range(2)]
    np.testing.assert_array_equal(rng_frames[0].depth_m, rng_frames[1].depth_m)  # same seed, same noise


def test_depth_noise_model():
    cfg = CameraConfig(**SMALL)
    clean = np.full((120, 160), 1.0, dtype=np.float32)
    clean[:, 80:] = 0.6  # a depth edge at column 80
    clean[:5, :5] = 0.0  # an invalid patch stays invalid
    noisy = add_depth_noise(clean, cfg, np.random.default_rng(0))
    assert np.all(noisy[:, 79:81] == 0)  # flying pixels at the edge are dropped
    assert np.all(noisy[:5, :5] == 0)
    far_side = noisy[10:, 5:75]
    assert_allclose(np.round(far_side / 0.001) * 0.001, far_side, atol=1e-6)  # whole millimetres
    sigma_1m = cfg.noise_sigma0_m + cfg.noise_k_per_m * 0.6**2
    assert far_side.mean() == pytest.approx(1.0, abs=2e-4)
    assert far_side.std() == pytest.approx(math.sqrt(sigma_1m**2 + 0.001**2 / 12), rel=0.1)
    assert noisy[10:, 85:].std() < far_side.std()  # σ grows with distance
    assert not np.array_equal(noisy, add_depth_noise(clean, cfg, np.random.default_rng(1)))


def test_render_with_noise_needs_an_rng(client):
    with pytest.raises(ValueError, match="needs an rng"):
        render(client, CameraConfig(**SMALL, depth_noise=True))


def test_camera_json_has_the_design_fields():
    cfg = CameraConfig()
    T_world_base = G.make_T(G.rot_z(0.3), [0.1, -0.2, 0.0])
    js = json.loads(json.dumps(cfg.to_json_dict(T_world_base)))
    assert set(js) >= {"fx", "fy", "cx", "cy", "width", "height", "depth_scale", "T_base_cam", "fps"}
    assert (js["width"], js["height"], js["fps"]) == (640, 480, 30.0)
    assert (js["cx"], js["cy"]) == (319.5, 239.5)
    assert js["depth_scale"] * 65535 >= cfg.far
    assert_allclose(np.asarray(js["T_base_cam"]), G.invert(T_world_base) @ cfg.T_world_cam, atol=1e-12)
    with pytest.raises(ValueError, match="renderer"):
        CameraConfig(renderer="vulkan")


def test_default_camera_sees_the_whole_work_area():
    cfg = CellConfig(with_robot=False, camera=CameraConfig(width=160, height=120, fx=150, fy=150, depth_noise=False))
    with Cell(cfg) as cell:
        frame = cell.render()
        for x in cfg.work_area_x_m:
            for y in cfg.work_area_y_m:
                u, v = cell.project_world(np.array([x, y, 0.0]))
                assert 2 <= u <= 157 and 2 <= v <= 117, (x, y, u, v)
                assert frame.seg[int(round(v)), int(round(u))] == cell.table
        centre = np.array([np.mean(cfg.work_area_x_m), np.mean(cfg.work_area_y_m), 0.0])
        distance = np.linalg.norm(cfg.camera.T_world_cam[:3, 3] - centre)
        assert 0.8 <= distance <= 1.0
