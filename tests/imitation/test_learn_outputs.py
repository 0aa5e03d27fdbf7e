"""What ``learn`` writes beside skill.json, on a small constructed recording (blank frames, a representation made here).

The scene: shaft1 carried from the table into the baseplate's hole, then gear1 onto shaft1, which the gear hides
once it is on it. By pixels (Algorithm 1's step 11 and its proximity variant) gear1 lands on the baseplate, the only
part seen next to it; in 3-D it sits on shaft1 (read from before the shaft was hidden): the chain's O⊥ differs from
the pixel guess, the case the energy plot once labelled wrongly.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.imitation import learn as learn_module
from pipeline.imitation.learn import LEARN_CONFIG_FILE, LearnConfig, learn, load_learn_config
from pipeline.imitation.plots import energy_figure
from pipeline.imitation.segmentation import KineticEnergyConfig
from pipeline.imitation.skill import load_skill
from pipeline.io.recording import CameraInfo, write_frame, write_index
from pipeline.io.representation import Representation

FPS = 30.0
W, H = 160, 120
LABELS = ["baseplate", "shaft1", "gear1"]


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """(demo folder, representation path): two procedures, shaft1 → baseplate then gear1 → shaft1."""
    root = tmp_path_factory.mktemp("learn_outputs")
    rng = np.random.default_rng(0)
    cam = CameraInfo(150.0, 150.0, 79.5, 59.5, W, H, 1e-3, np.eye(4), FPS)
    T_cam_world = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(-120)), [0.0, 0.1, 0.9])
    moves = [  # (part, start on the table, goal in the plate's frame, first frame, last frame)
        (1, [0.15, 0.08, 0.0], [-0.03, 0.01, 0.002], 30, 75),
        (2, [0.12, -0.08, 0.0], [-0.03, 0.01, 0.012], 120, 168),
    ]
    n = 230
    p_world = np.zeros((n, 3, 3))
    p_world[:, 1], p_world[:, 2] = moves[0][1], moves[1][1]
    yaw = np.zeros((n, 3))
    for j, start, goal, a, b in moves:
        for i in range(n):
            s = _min_jerk(np.clip((i - a) / (b - a), 0.0, 1.0))
            p_world[i, j] = (1 - s) * np.array(start) + s * np.array(goal) + [0, 0, 0.08 * np.sin(np.pi * s)]
            yaw[i, j] = 0.8 * s
    poses = np.zeros((n, 3, 4, 4))
    for i in range(n):
        for j in range(3):
            poses[i, j] = T_cam_world @ G.make_T(G.rot_z(yaw[i, j]), p_world[i, j])
    poses[:, :, :3, 3] += rng.normal(0, 2e-4, (n, 3, 3))
    valid = np.ones((n, 3), bool)
    valid[150:, 1] = False  # shaft1 hidden by gear1 and the hand as the gear comes down onto it
    pixels = np.array([[G.project(cam.K, poses[i, j, :3, 3]) for j in range(3)] for i in range(n)])
    pixels += rng.normal(0, 0.3, pixels.shape)
    demo_dir = root / "demo"
    for sub in ("rgb", "depth"):
        (demo_dir / sub).mkdir(parents=True)
    (demo_dir / "camera.json").write_text(json.dumps(cam.to_json()))
    rgb, depth = np.full((H, W, 3), 90, np.uint8), np.full((H, W), 0.9, np.float32)
    for i in range(n):
        write_frame(demo_dir, i, rgb, depth, cam.depth_scale)
    write_index(demo_dir, n, FPS)
    rep_path = root / "repr" / "representation.npz"
    rep_path.parent.mkdir()
    rep = Representation(labels=np.array(LABELS), t=np.arange(n) / FPS, pixels=pixels, poses=poses, valid=valid)
    rep.save(rep_path)
    return demo_dir, rep_path


@pytest.fixture(scope="module")
def learned(demo, tmp_path_factory):
    """(skill folder, LearnConfig given, labels the energy plot was written with, the pixel O⊥ guesses)."""
    demo_dir, rep_path = demo
    out = tmp_path_factory.mktemp("learned") / "skill"
    cfg = LearnConfig(segmentation=KineticEnergyConfig(t_hat_s=0.45), n_weights=30)
    seen = {}
    real_plot = learn_module.plot_energy

    def spy(seg, path, procedures=None):
        seen["labels"] = real_plot(seg, path, procedures=procedures)
        seen["pixel"] = [f"{p.target} → {p.reference}" for p in seg.procedures]
        seen["figure"] = [t.get_text() for t in energy_figure(seg, procedures).axes[0].texts]
        return seen["labels"]

    mp = pytest.MonkeyPatch()
    mp.setattr(learn_module, "plot_energy", spy)
    try:
        learn(demo_dir, out, cfg, repr_path=rep_path, progress=False)
    finally:
        mp.undo()
    return out, cfg, seen


def test_the_energy_plot_is_labelled_with_the_chain_skill_json_holds(learned):
    out, _, seen = learned
    chain = [f"{p['target']} → {p['reference']}" for p in json.loads((out / "skill.json").read_text())["procedures"]]
    assert chain == ["shaft1 → baseplate", "gear1 → shaft1"]
    assert seen["pixel"] == ["shaft1 → baseplate", "gear1 → baseplate"]  # the case: by pixels, another O⊥
    assert seen["labels"] == chain and seen["figure"] == chain
    assert (out / "plots" / "kinetic_energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learn_writes_its_config_beside_the_skill_and_it_round_trips(learned):
    out, cfg, _ = learned
    assert (out / LEARN_CONFIG_FILE).is_file() and (out / "skill.json").is_file()
    assert load_learn_config(out) == cfg
    assert LearnConfig.from_json(json.loads(json.dumps(LearnConfig().to_json()))) == LearnConfig()
    assert len(load_skill(out).procedures) == 2
    assert not [p for p in out.parent.iterdir() if p.name != "skill"]  # no temp folder left beside it


def test_a_learn_config_with_an_unknown_field_is_one_clear_error(tmp_path):
    from pipeline.errors import UserError

    d = LearnConfig().to_json()
    d["segmentation"]["t_hat"] = 0.5
    (tmp_path / LEARN_CONFIG_FILE).write_text(json.dumps(d))
    with pytest.raises(UserError, match="unknown KineticEnergyConfig fields t_hat; valid: .*t_hat_s"):
        load_learn_config(tmp_path)
