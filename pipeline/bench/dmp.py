"""DMP benchmark (DESIGN.md ``dmp``): our Cartesian DMP against movement_primitives, speed, DA-DMP rotation study.

    $ python cli.py bench dmp --json runs/bench/dmp.json
    >>> from pipeline.bench import dmp
    >>> result = dmp.run(seed=0); dmp.plot(result, "runs/bench/dmp_plots")

Every figure is measured in one run on one synthetic demo (:func:`synthetic_demo`), peers beside ours.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.geometry import R_to_quat, quat_error, quat_to_R, rotvec_to_R
from pipeline.imitation.da_dmp import DADMP, path_length, rotate_demo, shape_error
from pipeline.imitation.dmp import CartesianDMP

DURATION_S = 3.0
RATE_HZ = 100.0
N_WEIGHTS = 25  # the paper's N_bf
LEARN_N_WEIGHTS, LEARN_REGRESSION = 50, "lstsq"  # the DMP learn fits (pipeline/imitation/learn.py LearnConfig)
REPRODUCTION_TOL_M = 0.001  # learn's DMP reproduces the demo within 1 mm (same start and goal)
LENGTH_TOL = 0.01  # DA-DMP keeps the demo's path length within ±1 % in every configuration
ALPHA_Y, BETA_Y = 25.0, 6.25
ALPHA_X = float(np.log(100.0))  # = movement_primitives' canonical_system_alpha(0.01, ...): same phase, same basis
STEP_DEG = 20.0
N_CONFIGS = 18
SPEED_REPEATS = 7
Z_AXIS = np.array([0.0, 0.0, 1.0])


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time profile (Flash & Hogan 1985) on s ∈ [0, 1], clipped outside: zero velocity and
    acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def synthetic_demo(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A human-like pick-and-place demo in the reference part's frame, goal at the origin: ``T`` (301,), ``Y`` (301, 7).

    Lift off the table, a transfer whose path bows sideways (human reaches are curved), and a
    descent onto the goal from above; each a minimum-jerk profile, overlapping in time. The part yaws
    by 50-90° and tilts by up to 15° on the way. ``seed`` varies the start, bow and turn slightly.
    """
    rng = np.random.default_rng(seed)
    n = int(round(DURATION_S * RATE_HZ)) + 1
    T = np.linspace(0.0, DURATION_S, n)
    u = T / DURATION_S
    heading = np.deg2rad(20.0 + rng.uniform(-10.0, 10.0))
    dist = rng.uniform(0.25, 0.32)
    p0 = np.array([dist * np.cos(heading), dist * np.sin(heading), -0.02])
    bow = rng.uniform(0.03, 0.06)
    yaw0 = np.deg2rad(rng.uniform(50.0, 90.0))

    s_h = _min_jerk((u - 0.1) / 0.75)  # transfer
    lateral = np.array([-p0[1], p0[0]]) / np.linalg.norm(p0[:2])
    xy = p0[:2] * (1.0 - s_h)[:, None] + bow * lateral * np.sin(np.pi * s_h)[:, None]
    z = p0[2] + (0.12 - p0[2]) * _min_jerk(u / 0.5) + (0.0 - 0.12) * _min_jerk((u - 0.5) / 0.5)
    yaw = yaw0 * (1.0 - s_h)
    tilt = np.deg2rad(15.0) * np.sin(np.pi * _min_jerk(u))
    zeros = np.zeros(n)
    R = rotvec_to_R(np.stack([zeros, zeros, yaw], 1)) @ rotvec_to_R(np.stack([tilt, zeros, zeros], 1))
    return T, np.concatenate([xy, z[:, None], R_to_quat(R)], axis=1)


def _errors(Y: np.ndarray, Y_ref: np.ndarray) -> dict:
    return {"max_position_error_m": float(np.linalg.norm(Y[:, :3] - Y_ref[:, :3], axis=1).max()),
            "max_angle_error_rad": float(np.linalg.norm(quat_error(Y[:, 3:], Y_ref[:, 3:]), axis=1).max())}


def _ours(T: np.ndarray, Y: np.ndarray, regression: str = "lwr", n_weights: int = N_WEIGHTS) -> np.ndarray:
    dmp = CartesianDMP(n_weights=n_weights, alpha_y=ALPHA_Y, beta_y=BETA_Y, alpha_x=ALPHA_X, dt=1.0 / RATE_HZ,
                       regression=regression)
    return dmp.imitate(T, Y).open_loop(T)[1]


def _theirs(T: np.ndarray, Y: np.ndarray, **open_loop_kw) -> np.ndarray:
    from movement_primitives.dmp import CartesianDMP as MPCartesianDMP

    dmp = MPCartesianDMP(execution_time=T[-1] - T[0], dt=1.0 / RATE_HZ, n_weights_per_dim=N_WEIGHTS,
                         alpha_y=ALPHA_Y, beta_y=BETA_Y)
    dmp.imitate(T - T[0], Y)
    return dmp.open_loop(**open_loop_kw)[1][: len(T)]


def reference_match(T: np.ndarray, Y: np.ndarray) -> dict:
    """Ours vs movement_primitives' CartesianDMP on the same demo, gains, N_bf, phase and dt.

    The reference rollout uses movement_primitives' Euler position step: its default RK4 step (0.9.1)
    evaluates the forcing term at [t, t + dt/2, t + dt] instead of [t − dt, t − dt/2, t], so its
    rollout runs one dt ahead of the demo (``theirs_default_*`` below shows it, and that shifting it
    back by one sample removes almost all of its error).
    """
    ours, ours_ls = _ours(T, Y), _ours(T, Y, "lstsq")
    theirs = _theirs(T, Y, step_function="euler-cython")
    theirs_default = _theirs(T, Y)
    return {**_errors(ours, theirs),
            "ours_vs_demo": _errors(ours, Y),
            "theirs_vs_demo": _errors(theirs, Y),
            "ours_lstsq_vs_demo": _errors(ours_ls, Y),
            "ours_lwr_nbf50_vs_demo": _errors(_ours(T, Y, "lwr", 50), Y),  # LWR with learn's N_bf
            "ours_lstsq_vs_theirs": _errors(ours_ls, theirs),
            # the DMP that `learn` fits (LearnConfig: N_bf 50, least squares): judged within REPRODUCTION_TOL_M
            "learn_dmp_vs_demo": _errors(_ours(T, Y, LEARN_REGRESSION, LEARN_N_WEIGHTS), Y),
            "theirs_default_vs_demo": _errors(theirs_default, Y),
            "theirs_default_one_step_later_vs_demo": _errors(theirs_default[:-1], Y[1:]),
            "settings": {"n_weights": N_WEIGHTS, "alpha_y": ALPHA_Y, "beta_y": BETA_Y, "alpha_x": ALPHA_X,
                         "dt": 1.0 / RATE_HZ, "ours_regression": "lwr (Eq. 9)",
                         "theirs_regression": "least squares (ridge, lambda=0)",
                         "theirs_step_function": "euler-cython (int_dt 1 ms), quaternion: cython"}}


def speed(T: np.ndarray, Y: np.ndarray, repeats: int = SPEED_REPEATS) -> dict:
    """Learn + open-loop rollout, median wall time of ``repeats`` interleaved runs (after one warm-up each)."""
    runs = {"ours": lambda: _ours(T, Y), "theirs": lambda: _theirs(T, Y),
            "theirs_python": lambda: _theirs(T, Y, quaternion_step_function="python")}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for f in runs.values():
        f()
    for _ in range(repeats):
        for k, f in runs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {"ours_s": med["ours"], "movement_primitives_s": med["theirs"], "ratio": med["ours"] / med["theirs"],
            "movement_primitives_python_s": med["theirs_python"], "repeats": repeats,
            "note": "movement_primitives_s uses its defaults (Cython RK4 position, Cython quaternion Euler at "
                    "int_dt=1 ms); movement_primitives_python_s its pure-Python quaternion step"}


def _study_paths(T: np.ndarray, Y: np.ndarray):
    """Per configuration: angle (deg), rotated-demo reference, plain DMP and DA-DMP rollouts (each (n, 7))."""
    goal = Y[-1]
    plain = CartesianDMP(n_weights=N_WEIGHTS, alpha_y=ALPHA_Y, beta_y=BETA_Y, alpha_x=ALPHA_X).imitate(T, Y)
    da = DADMP(n_weights=N_WEIGHTS, alpha_y=ALPHA_Y, beta_y=BETA_Y, alpha_x=ALPHA_X).fit(T, Y, axis=Z_AXIS)
    for k in range(N_CONFIGS):
        deg = k * STEP_DEG
        ref = rotate_demo(Y, np.deg2rad(deg), Z_AXIS, goal[:3])  # the demo turned onto this configuration
        start = ref[0]  # the start pose (position and orientation) turned about the goal's z-axis
        Y_dmp = plain.configure(start=start, goal=goal).open_loop(T)[1]
        Y_da = da.plan(start, goal, T)[1]
        yield deg, da.angle_, ref, Y_dmp, Y_da


def rotation_study(T: np.ndarray, Y: np.ndarray) -> dict:
    """The paper's test (Fig. 4/5): goal fixed, start turned about the goal's z-axis in 20° steps."""
    configs = []
    for deg, phi, ref, Y_dmp, Y_da in _study_paths(T, Y):
        configs.append({"angle_deg": deg, "da_dmp_angle_rad": phi,
                        "length_dmp": path_length(Y_dmp), "length_da_dmp": path_length(Y_da),
                        "shape_error_dmp": shape_error(Y_dmp, ref), "shape_error_da_dmp": shape_error(Y_da, ref)})
    col = {k: np.array([c[k] for c in configs]) for k in configs[0]}
    demo_length = path_length(Y)
    return {"configurations": configs,
            "demo_length": demo_length,
            "da_dmp_not_longer_count": int(np.sum(col["length_da_dmp"] <= col["length_dmp"] + 1e-9)),
            # DA-DMP is judged on keeping the demo: its shape (error not above the plain DMP's) and its length
            "da_dmp_shape_not_worse_count": int(np.sum(col["shape_error_da_dmp"] <= col["shape_error_dmp"] + 1e-12)),
            "da_dmp_length_within_tol_count": int(np.sum(np.abs(col["length_da_dmp"] / demo_length - 1.0)
                                                         <= LENGTH_TOL)),
            "length_tolerance": LENGTH_TOL,
            "mean_length_dmp": float(col["length_dmp"].mean()),
            "mean_length_da_dmp": float(col["length_da_dmp"].mean()),
            "mean_shape_error_dmp": float(col["shape_error_dmp"].mean()),
            "mean_shape_error_da_dmp": float(col["shape_error_da_dmp"].mean())}


def run(seed: int = 0) -> dict:
    """All DESIGN.md ``dmp`` fields, measured in this run (about 10 s on 2 cores)."""
    T, Y = synthetic_demo(seed)
    return {"bench": "dmp", "seed": seed,
            "demo": {"duration_s": DURATION_S, "rate_hz": RATE_HZ, "samples": len(T), "length_m": path_length(Y)},
            "reference_match": reference_match(T, Y), "speed": speed(T, Y), "rotation_study": rotation_study(T, Y)}


def verdicts(result: dict) -> list[list[str]]:
    """The judged figures (target, measured, met?): learn's DMP reproduces the demo within 1 mm; DA-DMP keeps the
    demo's shape (not worse than the plain DMP) and length (±1 %) in every configuration of the rotation study."""
    rm, rs = result["reference_match"], result["rotation_study"]
    n = len(rs["configurations"])
    out = []
    if "learn_dmp_vs_demo" in rm:
        e = rm["learn_dmp_vs_demo"]["max_position_error_m"]
        out.append([f"learn's DMP (N_bf {LEARN_N_WEIGHTS}, least squares) reproduces the demo",
                    f"≤ {1e3 * REPRODUCTION_TOL_M:g} mm", f"{1e3 * e:.3f} mm",
                    "yes" if e <= REPRODUCTION_TOL_M else "no"])
    if "da_dmp_shape_not_worse_count" in rs:
        k = rs["da_dmp_shape_not_worse_count"]
        out.append(["DA-DMP keeps the demo's shape (error ≤ the plain DMP's)", f"{n} of {n}", f"{k} of {n}",
                    "yes" if k == n else "no"])
        k = rs["da_dmp_length_within_tol_count"]
        out.append([f"DA-DMP keeps the demo's length (±{100 * rs['length_tolerance']:g} %)", f"{n} of {n}",
                    f"{k} of {n}", "yes" if k == n else "no"])
    return out


def notes(result: dict) -> list[str]:
    """Sentences the results page prints under the tables, from the result's own numbers."""
    rs = result["rotation_study"]
    shorter = [c["angle_deg"] for c in rs["configurations"] if c["length_dmp"] < c["length_da_dmp"] - 1e-9]
    if not shorter:
        return []
    return [f"The paper's \"DA-DMP is shorter in all settings\" does not hold here: at start rotations of "
            f"{', '.join(f'{a:g}' for a in shorter)}° the plain DMP, whose forcing still pushes the way the demo went, "
            f"flattens the demo's sideways bow and so travels less than the demo-shaped DA-DMP path; DA-DMP is "
            f"therefore judged on keeping the demo's shape and length, not on being shorter."]


def rows(result: dict) -> tuple[list[str], list[list]]:
    """Summary table for the CLI."""
    rm, sp, rs = result["reference_match"], result["speed"], result["rotation_study"]
    mm = lambda e: f"{1e3 * e['max_position_error_m']:.3f} mm / {np.rad2deg(e['max_angle_error_rad']):.3f} deg"  # noqa: E731
    return ["measure", "value"], [
        *([[f"learn's DMP (N_bf {LEARN_N_WEIGHTS}, lstsq) vs demo", mm(rm["learn_dmp_vs_demo"])]]
          if "learn_dmp_vs_demo" in rm else []),
        ["paper's DMP (LWR, N_bf 25) vs demo", mm(rm["ours_vs_demo"])],
        ["ours (lstsq) vs demo", mm(rm["ours_lstsq_vs_demo"])],
        *([["ours (LWR, N_bf 50) vs demo", mm(rm["ours_lwr_nbf50_vs_demo"])]]
          if "ours_lwr_nbf50_vs_demo" in rm else []),
        ["movement_primitives (Euler) vs demo", mm(rm["theirs_vs_demo"])],
        ["movement_primitives (default RK4) vs demo", mm(rm["theirs_default_vs_demo"])],
        ["ours vs movement_primitives", mm(rm)],
        ["learn+rollout ours / theirs", f"{1e3 * sp['ours_s']:.1f} ms / {1e3 * sp['movement_primitives_s']:.1f} ms"
                                        f" (ratio {sp['ratio']:.2f})"],
        ["DA-DMP not longer than DMP", f"{rs['da_dmp_not_longer_count']} of {len(rs['configurations'])}"],
        ["mean length DMP / DA-DMP", f"{rs['mean_length_dmp']:.3f} m / {rs['mean_length_da_dmp']:.3f} m"
                                     f" (demo {rs['demo_length']:.3f} m)"],
        ["mean shape error DMP / DA-DMP", f"{1e3 * rs['mean_shape_error_dmp']:.2f} mm / "
                                          f"{1e3 * rs['mean_shape_error_da_dmp']:.2f} mm"],
    ]


def _euler_zyx_deg(Q: np.ndarray) -> np.ndarray:
    """Yaw-pitch-roll (deg) of quaternions (n, 4), for plots only (the paper shows Euler angles too)."""
    R = quat_to_R(Q)
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    return np.rad2deg(np.unwrap(np.stack([yaw, pitch, roll], axis=1), axis=0))


def plot(result: dict, out_dir: str | Path) -> list[Path]:
    """Fig. 4/5-style PNGs: the 18 paths of both methods, their components over time, lengths and shape errors.

    The trajectories are recomputed from ``result["seed"]`` (deterministic) rather than stored in the JSON.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    T, Y = synthetic_demo(result.get("seed", 0))
    paths = list(_study_paths(T, Y))
    written = []

    fig = plt.figure(figsize=(12, 5.5))
    for j, (title, idx) in enumerate([("DMP", 3), ("DA-DMP", 4)]):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        for p in paths:
            ax.plot(*p[idx][:, :3].T, lw=1.0, color=plt.cm.hsv(p[0] / 360.0))
        ax.plot(*Y[:, :3].T, "k--", lw=2.0, label="demo")
        ax.scatter(*Y[-1, :3], color="k", s=30, label="goal")
        ax.set(title=f"{title}: start turned about the goal's z in {STEP_DEG:.0f}° steps",
               xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
        ax.legend(loc="upper left")
    fig.tight_layout()
    written.append(out_dir / "dmp_rotation_paths.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, 6, figsize=(18, 6), sharex=True)
    labels = ["x [m]", "y [m]", "z [m]", "yaw [deg]", "pitch [deg]", "roll [deg]"]
    for i, (title, idx) in enumerate([("DMP", 3), ("DA-DMP", 4)]):
        for p in paths:
            comp = np.concatenate([p[idx][:, :3], _euler_zyx_deg(p[idx][:, 3:])], axis=1)
            for k in range(6):
                axes[i, k].plot(T, comp[:, k], lw=0.8, color=plt.cm.hsv(p[0] / 360.0))
        for k in range(6):
            axes[i, k].set_title(f"{title}: {labels[k]}", fontsize=9)
            axes[1, k].set_xlabel("t [s]")
    fig.tight_layout()
    written.append(out_dir / "dmp_rotation_components.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)

    cfg = result["rotation_study"]["configurations"]
    deg = np.array([c["angle_deg"] for c in cfg])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, key, unit, scale in [(axes[0], "length", "path length [m]", 1.0),
                                 (axes[1], "shape_error", "shape error [mm]", 1e3)]:
        ax.bar(deg - 4, [scale * c[f"{key}_dmp"] for c in cfg], width=8, label="DMP")
        ax.bar(deg + 4, [scale * c[f"{key}_da_dmp"] for c in cfg], width=8, label="DA-DMP")
        ax.set(xlabel="start rotation about the goal's z [deg]", ylabel=unit, xticks=deg)
        ax.tick_params(axis="x", labelsize=7)
        ax.legend()
    demo_len = result["rotation_study"]["demo_length"]
    axes[0].axhline(demo_len, color="k", ls="--", lw=1, label="demo")
    lengths = [c[k] for c in cfg for k in ("length_dmp", "length_da_dmp")] + [demo_len]
    axes[0].set_ylim(0.95 * min(lengths), 1.02 * max(lengths))  # bars from 0 would hide a few-% difference
    axes[0].legend()
    fig.tight_layout()
    written.append(out_dir / "dmp_rotation_lengths.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written
