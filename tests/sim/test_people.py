"""The population of demonstrators and the camera presets: ranges, names, and what a no-pause person does."""

from dataclasses import asdict

import numpy as np
import pybullet as p
import pytest

import cli
from pipeline.errors import UserError
from pipeline.sim.camera import CAMERAS, camera_preset
from pipeline.sim.demonstrator import Demonstrator, DemonstratorConfig
from pipeline.sim.people import PEOPLE, PERSON_NAMES, POPULATION, TIMED_PHASES, person, sample_person
from pipeline.sim.record import RecordConfig, build_world
from pipeline.sim.scene import sample_layout

BASE = DemonstratorConfig()


def _within_population(cfg: DemonstratorConfig) -> None:
    R = POPULATION
    for ph in TIMED_PHASES:
        for v, v0 in zip(getattr(cfg, ph), getattr(BASE, ph)):
            assert R["tempo"].holds(v / v0), (ph, v / v0)
    assert R["close_s"].holds(cfg.close_s) and R["release_s"].holds(cfg.release_s)
    assert all(R["pause_s"].holds(v) for v in cfg.pause_s)
    assert cfg.return_to_rest == (cfg.pause_s[1] > 0)  # no pause at all: no rest either
    assert R["tremor_m"].holds(cfg.tremor_m) and R["jitter"].holds(cfg.jitter)
    for k in ("hesitate_p", "correct_p", "correct_m", "regrasp_p", "stand_rad"):
        assert R[k].holds(getattr(cfg, k)), k
    assert R["grasp_yaw_half_rad"].holds(cfg.grasp_yaw_rad[1]) and cfg.grasp_yaw_rad[0] == -cfg.grasp_yaw_rad[1]


@pytest.mark.parametrize("seed", range(40))
def test_a_drawn_person_stays_within_the_documented_ranges(seed):
    cfg, knobs = sample_person(np.random.default_rng(seed))
    assert set(knobs) == set(POPULATION)
    _within_population(cfg)


def test_random_draws_cover_both_ends_of_the_tempo_and_no_pause():
    draws = [sample_person(np.random.default_rng(s))[1] for s in range(200)]
    tempo = [d["tempo"] for d in draws]
    assert min(tempo) < 0.6 and max(tempo) > 1.9
    assert sum(d["pause_s"] == 0 for d in draws) >= 20


@pytest.mark.parametrize("name", [n for n in PEOPLE if n != "default"])
def test_named_people_are_members_of_the_population(name):
    _within_population(person(name))


def test_default_person_is_the_default_config():
    assert asdict(person("default")) == asdict(BASE)
    assert BASE.return_to_rest and BASE.regrasp_p == BASE.hesitate_p == BASE.correct_p == 0.0


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(UserError, match="valid: default, brisk.*random"):
        person("speedy")
    with pytest.raises(UserError, match="unknown person 'speedy'; valid: default"):
        RecordConfig(person="speedy")
    with pytest.raises(UserError, match="unknown camera 'webcam'; valid: default, close_steep, far_flat, kinect_720p"):
        RecordConfig(camera="webcam")


def test_cli_help_names_match_the_modules():
    assert (*cli.PERSONS_HELP, "random") == PERSON_NAMES
    assert cli.CAMERAS_HELP == tuple(CAMERAS)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_every_camera_sees_the_whole_work_area(name):
    from pipeline import geometry as G
    from pipeline.sim.scene import WORK_AREA_X, WORK_AREA_Y

    cam = camera_preset(name, depth_noise=False)
    corners = np.array([[x, y, z] for x in WORK_AREA_X for y in WORK_AREA_Y for z in (0.0, 0.12)])
    pts = G.transform_points(G.invert(cam.T_world_cam), corners)
    assert (pts[:, 2] > 0.3).all()
    uv = G.project(cam.K, pts)
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < cam.width - 1).all(), uv
    assert (uv[:, 1] > 0).all() and (uv[:, 1] < cam.height - 1).all(), uv


def _script_hand_path(cfg: DemonstratorConfig, n_procedures: int, seed: int = 5):
    """Run the demonstrator without a camera; the hand's position at every physics step and the gt procedures."""
    client = p.connect(p.DIRECT)
    try:
        p.setTimeStep(cfg.dt_s, physicsClientId=client)
        ids = build_world(client, sample_layout(np.random.default_rng(seed), "general"),
                          camera_preset("default", depth_noise=False))
        demo = Demonstrator(client, ids, ["shaft1", "gear0", "gear1", "shaft2", "gear2", "gear3"],
                          np.random.default_rng(seed), cfg)
        path = []
        for _ in demo.script(n_procedures):
            path.append(demo.hand.T_world_H[:3, 3].copy())
            p.stepSimulation(physicsClientId=client)
        return np.asarray(path), demo.procedures
    finally:
        p.disconnect(client)


def _still(path: np.ndarray, dt: float, window_s: float = 0.1) -> np.ndarray:
    """Per step: the hand moves less than 3 mm over the next 0.1 s (a tremor of ≤ 1.5 mm does not count)."""
    k = int(round(window_s / dt))
    d = np.linalg.norm(path[k:] - path[:-k], axis=1)
    return np.concatenate([d < 0.003, np.zeros(k, bool)])


def test_a_no_pause_person_reaches_for_the_next_part_as_the_hand_withdraws():
    """Between one release and the next lift the hand never rests longer than its fingers take to open or close,
    and never goes back to its rest beside the table (the paper's teacher 'without any pause')."""
    cfg = person("no_pause")
    path, procs = _script_hand_path(cfg, 2)
    assert len(procs) == 2
    still = _still(path, cfg.dt_s)
    rest = np.asarray(BASE.rest_world)
    for a, b in zip(procs, procs[1:]):
        run, longest = 0, 0
        for s in still[a.i_end:b.i_start]:
            run = run + 1 if s else 0
            longest = max(longest, run)
        assert longest * cfg.dt_s <= max(cfg.close_s, cfg.release_s) + 0.1, longest * cfg.dt_s
        assert np.linalg.norm(path[a.i_end:b.i_start] - rest, axis=1).min() > 0.15  # not back at rest
        # the next lift follows within the phases' longest durations (release, up, reach, descend, close)
        most = (cfg.release_s + 0.4 * cfg.retreat_s[1] + cfg.reach_s[1] + cfg.descend_s[1]) * (1 + cfg.jitter)
        assert (b.i_start - a.i_end) * cfg.dt_s <= most + cfg.close_s + 0.05


def test_the_default_person_rests_between_procedures():
    path, procs = _script_hand_path(BASE, 2)
    a, b = procs
    assert _still(path, BASE.dt_s)[a.i_end:b.i_start].sum() * BASE.dt_s >= BASE.pause_s[0]
