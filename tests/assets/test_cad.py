"""The CAD product: generator determinism, assembly.json consistency, and physical seating."""

import filecmp
import importlib.util
import math
import sys

import numpy as np
import pybullet as p
import pytest
import trimesh

from pipeline import geometry as G
from pipeline.product import CAD_DIR, PART_NAMES, load_assembly, meshing_yaw
from pipeline.sim.bullet import get_base_T, load_urdf_at

SPEC = load_assembly()
DT = 1.0 / 240.0


def _generator():
    spec = importlib.util.spec_from_file_location("cad_generate", CAD_DIR / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["cad_generate"] = mod  # dataclasses look their module up here
    spec.loader.exec_module(mod)
    return mod


def test_generator_is_deterministic_and_matches_committed_files(tmp_path):
    _generator().generate(tmp_path)
    for name in PART_NAMES:
        for suffix in (".urdf", ".obj"):
            assert filecmp.cmp(tmp_path / f"{name}{suffix}", CAD_DIR / f"{name}{suffix}", shallow=False), (
                f"{name}{suffix} differs from the committed file: run `make assets` and commit")
    assert filecmp.cmp(tmp_path / "assembly.json", CAD_DIR / "assembly.json", shallow=False)


def test_assembly_json_is_consistent():
    assert set(SPEC.parts) == set(PART_NAMES)
    assert SPEC.parts["baseplate"].reference is None
    SPEC.check_order(SPEC.default_order)  # every part once, each after its reference
    assert list(SPEC.default_order) == ["gear0", "shaft1", "gear1", "shaft2", "gear2", "gear3"]
    for name, part in SPEC.parts.items():
        if name == "baseplate":
            continue
        assert part.reference in PART_NAMES
        T = part.T_ref_part
        assert T.shape == (4, 4)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        # mounted along the common assembly axis: no tilt relative to the reference
        assert G.axis_tilt(np.eye(3), T[:3, :3]) < 1e-9
    for c in SPEC.clearances_m.values():
        assert 0.0001 <= c <= 0.001  # a few tenths of a millimetre up to one millimetre
    # meshing gears sit at the sum of their pitch radii
    m = SPEC.gear_module_m
    for name, part in SPEC.parts.items():
        if part.meshes_with:
            other = SPEC.parts[part.meshes_with]
            d = np.linalg.norm(SPEC.T_base_part_mounted(name)[:2, 3] - SPEC.T_base_part_mounted(other.name)[:2, 3])
            assert d == pytest.approx(0.5 * m * (part.teeth + other.teeth), abs=1e-9)


def test_order_checks_refuse_bad_orders():
    with pytest.raises(ValueError, match="before its reference"):
        SPEC.check_order(["gear1", "shaft1", "gear0", "shaft2", "gear2", "gear3"])
    with pytest.raises(ValueError, match="unknown part"):
        SPEC.check_order(["gear9", "shaft1", "gear1", "shaft2", "gear2", "gear3"])
    with pytest.raises(ValueError, match="once"):
        SPEC.check_order(["gear0", "shaft1"])


def test_meshes_are_watertight_with_realistic_sizes():
    for name in PART_NAMES:
        mesh = trimesh.load(CAD_DIR / f"{name}.obj", force="mesh")
        assert mesh.is_watertight, name
        ext = mesh.extents
        if name == "baseplate":
            assert 0.18 <= ext[0] <= 0.22 and 0.13 <= ext[1] <= 0.17
        elif name.startswith("gear"):
            assert 0.040 <= ext[0] <= 0.080, (name, ext)
        else:
            assert 0.010 <= ext[0] <= 0.014, (name, ext)


def _drop_sequence(half_pitch_part: str | None = None) -> dict[str, tuple[float, float, float]]:
    """Mount the default order by dropping each part from 2 cm above its mounted pose.

    Returns per part (lateral mm, height mm, tilt deg) relative to its reference, measured after
    1 s of settling. ``half_pitch_part``: that gear is turned by half a tooth pitch first.
    """
    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(DT, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=20, physicsClientId=cid)
        ids = {"baseplate": load_urdf_at(CAD_DIR / "baseplate.urdf", np.eye(4), cid, fixed=True)}
        errors = {}
        for name in SPEC.default_order:
            part = SPEC.parts[name]
            T_target = get_base_T(ids[part.reference], cid) @ part.T_ref_part
            if part.meshes_with:
                # The meshing phase follows the mating gear as it actually settled (it may have
                # turned a little on its shaft).
                T_base = get_base_T(ids["baseplate"], cid)
                yaw = meshing_yaw(SPEC, name, G.invert(T_base) @ get_base_T(ids[part.meshes_with], cid))
                T_target[:3, :3] = T_base[:3, :3] @ G.rot_z(yaw)
            T0 = T_target.copy()
            if name == half_pitch_part:
                T0 = T0 @ G.make_T(G.rot_z(math.pi / part.teeth), np.zeros(3))
            T0[2, 3] += 0.02
            ids[name] = load_urdf_at(part.urdf, T0, cid)
            for _ in range(int(1.0 / DT)):
                p.stepSimulation(physicsClientId=cid)
            T = get_base_T(ids[name], cid)
            errors[name] = (1e3 * float(np.linalg.norm(T[:2, 3] - T_target[:2, 3])),
                            1e3 * float(T[2, 3] - T_target[2, 3]),
                            math.degrees(float(G.axis_tilt(T[:3, :3], T_target[:3, :3]))))
        return errors
    finally:
        p.disconnect(cid)


def test_every_part_seats_when_dropped_aligned():
    for name, (lateral, height, tilt) in _drop_sequence().items():
        # the success criterion of DESIGN.md: 2 mm lateral, 2 mm height, 3° tilt
        assert lateral <= 2.0 and abs(height) <= 2.0 and tilt <= 3.0, (name, lateral, height, tilt)


@pytest.mark.parametrize("gear", ["gear1", "gear2"])
def test_gear_turned_half_a_tooth_pitch_does_not_seat(gear):
    errors = _drop_sequence(half_pitch_part=gear)
    lateral, height, tilt = errors[gear]
    assert height > 3.0, (gear, errors[gear])  # rests tooth-on-tooth on its mating gear


def test_a_gear_resting_on_another_comes_after_it():
    """gear3 is mounted one gear thickness above gear2 on shaft2: put on first it would slide down to the plate
    and gear2 could no longer go under it, so the product refuses that order (and the random orders of the
    benches never draw it)."""
    assert SPEC.rests_on("gear3") == "gear2"
    assert SPEC.rests_on("gear2") is None and SPEC.rests_on("gear1") is None and SPEC.rests_on("baseplate") is None
    with pytest.raises(ValueError, match="gear3 before gear2, which it rests on"):
        SPEC.check_order(["gear0", "shaft1", "gear1", "shaft2", "gear3", "gear2"])
    SPEC.check_order(["shaft2", "gear0", "shaft1", "gear1", "gear2", "gear3"])
