"""F/T-guided compliant insertion: how a position-controlled arm puts a part into a 0.2–0.3 mm fit.

    >>> res = insert(servo, monitor, T_base_seat_tcp, axis_base, p_axis_tcp, InsertConfig(), yaw_search_rad=π/20)
    >>> res.status, res.depth_left_m, res.peak_force_n

Perception is ~1 mm accurate and the fits have 0.2–0.3 mm of radial clearance, so descending along a
planned line would jam or land on the rim. Instead, from the pre-insert pose above the seat, every
control period (an admittance law on the tared wrist force, in the base frame):

* axial: descend at ``free_speed_m_s`` while not in contact; in contact, regulate the axial contact
  force to ``push_n`` (well below the 10 N collision threshold): v = k_axial · (push − f_axial);
* lateral: move along the measured lateral contact force, v = k_lateral · f_lateral, so the 45°
  lead-in chamfers (assets/cad, 1 mm) pull the part onto the axis; at most ``max_offset_m`` off;
* slow (2 mm/s) near every height where a contact is expected (the reference's top, a mating gear's
  teeth) and near the seat, faster in free space and while sliding without resistance;
* lateral admittance gain high around the first contact (the chamfers), low inside the bore (a stiff
  loop chatters against the bore: measured 10-20 N oscillations); the descent pauses while the lateral
  force exceeds ``lateral_hold_n``;
* stuck (in contact, no axial progress for ``stuck_s``): if the part is within ``bottom_tol_m`` of the
  expected seat it has bottomed out (the seat estimate is that far off) — done; otherwise search:
  a gear whose teeth land on its mate's teeth turns slowly about its axis by up to half a tooth pitch
  each way until it drops; any part then tries a small lateral spiral; a part that is still stuck but
  already engaged (its bore on the shaft) is let go (``released_engaged``) and gravity finishes;
* seated when the measured TCP is within ``seat_tol_m`` of the seat along the axis and the part presses on
  something; without contact it goes on down, up to ``overtravel_m`` past the expected seat: the depth is
  found by force, the learned goal gives the axis (a shaft standing in its hole shows only its upper part; its
  height along the axis read from the demo was 5-10 mm high, measured on demos 0 and 501).

The collision check stays on throughout with the same 10 N threshold; insertion contact forces are
regulated to ``push_n`` = 3 N (2 N while searching), so no separate contact budget is needed; contact
impacts stay below ~6 N at the 2 mm/s approach speed near contact (measured; 5 mm/s gave 8.7 N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.reproduction.motion import COLLISION, OK, Servo
from pipeline.reproduction.safety import ForceMonitor


@dataclass
class InsertConfig:
    free_speed_m_s: float = 0.015  # above the expected first contact
    slow_speed_m_s: float = 0.002  # within slow_zone_m of the expected first contact and of the seat: a
    # stiff position-controlled arm meeting a rigid part at 5 mm/s gives an 8.7 N impact spike (measured)
    inside_speed_m_s: float = 0.008  # in between, when no contact force is felt (sliding down the bore)
    slow_zone_m: float = 0.003
    touch_n: float = 1.5  # axial force that counts as contact
    push_n: float = 3.0  # regulated axial contact force
    search_push_n: float = 2.0  # … while searching (turning a gear tooth-on-tooth, spiralling)
    k_axial_m_s_n: float = 0.002  # admittance gains
    k_lateral_m_s_n: float = 0.004
    k_lateral_inside_m_s_n: float = 0.001
    max_lateral_speed_m_s: float = 0.008
    lateral_hold_n: float = 3.0  # lateral contact force above which the descent pauses (backs off above 2×)
    max_offset_m: float = 0.003
    force_filter: float = 0.3  # first-order low-pass weight of each new reading
    seat_tol_m: float = 0.0008
    bottom_tol_m: float = 0.0025
    stuck_s: float = 0.6
    stuck_progress_m: float = 0.0002
    yaw_speed_rad_s: float = 0.12
    # A part landing flat beside the entry (further off than the ~2 mm the two 1 mm chamfers capture) is found by an
    # Archimedean spiral out to spiral_radius_m, spiral_turns turns (pitch 1 mm) in spiral_s: gears landed 3.9 mm off
    # on a mounted shaft's top (a lean the camera underestimates), where 1.5 mm did not reach; the spiral is centred
    # where the lateral compliance has left the part when it stalls, up to a millimetre further off, so it reaches 5 mm
    # (a shaft 3.5 mm beside its hole, 8 noise seeds: 4 seated with 4 mm, 5 with 5 mm; the others stall or collide)
    # (tests/reproduction/test_executor.py::test_shaft_landing_beside_its_hole_finds_it_by_the_spiral_search).
    spiral_radius_m: float = 0.005
    spiral_turns: float = 5.0
    spiral_s: float = 10.0
    spiral_found_m: float = 0.0005  # the part went this far down during the spiral: found, the spiral stops there
    # The fine spiral (3 turns in 4 s, compliant, search push) for a part stuck in the entry's chamfer, or after the
    # wide one found the entry: a wide one there dragged a shaft 1.9 mm into its hole and wedged it.
    fine_spiral_radius_m: float = 0.0015
    fine_spiral_turns: float = 3.0
    fine_spiral_s: float = 4.0
    spiral_push_n: float = 1.0  # light while sliding over a face: at 2 N the face's friction turned a held gear 6°
    # about the pads' line
    timeout_s: float = 30.0  # a tooth-phase search (~3 s), a wide (8 s) and a fine (4 s) spiral fit in it
    press_s: float = 0.3  # hold the push this long once seated
    seat_still_s: float = 0.15  # pressing without progress this long at the seat: seated
    overtravel_m: float = 0.012  # how far below the expected seat it may look for the bottom (see the docstring)


@dataclass
class InsertResult:
    status: str  # seated, bottomed, released_engaged, stuck, collision, ik_failed, timeout
    depth_left_m: float  # measured TCP height above the expected seat at the end
    peak_force_n: float
    duration_s: float
    yaw_searched_rad: float = 0.0
    lateral_offset_m: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status in ("seated", "bottomed", "released_engaged")


def _pose(T_seat: np.ndarray, axis: np.ndarray, p_axis: np.ndarray, h: float, offset: np.ndarray,
          yaw: float) -> np.ndarray:
    """The seat pose raised by ``h`` along ``axis``, shifted by ``offset`` and turned by ``yaw`` about
    the part's axis (the line through ``p_axis`` (3,) along ``axis``)."""
    T = G.rotate_about_axis(T_seat, axis, yaw, p_axis) if yaw != 0.0 else T_seat.copy()
    T[:3, 3] += h * axis + offset
    return T


def insert(servo: Servo, monitor: ForceMonitor, T_base_seat_tcp: np.ndarray, axis_base: np.ndarray,
           p_axis_base: np.ndarray, cfg: InsertConfig | None = None,
           yaw_search_rad: float | None = None, contact_height_m: float = 0.0,
           more_contacts_m: tuple[float, ...] = (), release_engaged_m: float | None = None,
           release_below_m: float | None = None) -> InsertResult:
    """Insert from the current commanded pose (above the seat on its axis) down to ``T_base_seat_tcp``.

    ``axis_base`` (3,): the reference's assembly axis (unit, base frame); ``p_axis_base`` (3,): a point on
    the part's axis at the seat; ``yaw_search_rad``: half-width of the tooth-phase search (None: none);
    ``contact_height_m``: where along the axis (above the seat) the first contact is expected: the
    descent is slow from ``slow_zone_m`` above it; ``more_contacts_m``: further heights where it may meet
    something (a mating gear's teeth), slow there too. ``release_engaged_m``: if the search is exhausted
    while the part is at least this deep below the first contact (its bore or shank is on the shaft or in
    the hole), end with ``released_engaged``: the caller opens the gripper and gravity finishes the fit
    (an aligned part drops in and seats, tests/assets/test_cad.py), instead of giving up.
    ``release_below_m``: end with ``released_engaged`` as soon as the part is this low above the seat
    (gears: engaged on their shaft and past every tooth contact; gravity slides them the rest of the way)."""
    cfg = cfg or InsertConfig()
    robot = servo.robot
    dt = robot.dt
    a = np.asarray(axis_base, float) / np.linalg.norm(axis_base)
    T_seat = np.asarray(T_base_seat_tcp, float)
    h = float((servo.T_cmd[:3, 3] - T_seat[:3, 3]) @ a)
    offset = servo.T_cmd[:3, 3] - T_seat[:3, 3] - h * a
    yaw, f_filt = 0.0, np.zeros(3)
    contact = False
    best_h, best_t = math.inf, 0.0
    search: list[tuple[str, float]] = []  # remaining search moves
    searched = 0.0
    spiral_t, spiral_h, spiral_r = None, 0.0, 0.0
    fine_left = True  # the fine spiral is still to be tried (again after the wide one found the entry)
    wide_used = False  # the wide one is started only on the face the part first meets, once
    max_off = cfg.max_offset_m
    peak = 0.0
    n_max = int(cfg.timeout_s / dt)
    status = "timeout"
    for k in range(n_max):
        t = k * dt
        f_filt = (1 - cfg.force_filter) * f_filt + cfg.force_filter * monitor.force_base()
        f_ax = float(f_filt @ a)  # the environment pushing the tool back up the axis (> 0 in contact)
        f_lat = f_filt - f_ax * a  # a chamfer pushes the part towards the axis: comply along it
        peak = max(peak, monitor.last_delta_n)
        h_meas = float((servo.T_measured()[:3, 3] - T_seat[:3, 3]) @ a)
        if h_meas <= cfg.seat_tol_m and ((f_ax > cfg.touch_n and t - best_t > cfg.seat_still_s)
                                         or h_meas <= -cfg.overtravel_m):
            # on the seat: pressing on it and no longer going down (on a chamfer it still does); or as deep as it
            # may go without meeting anything (deep in the hole or on the shaft: let go, gravity finishes)
            status = "seated" if h_meas > -cfg.overtravel_m else "released_engaged"
            break
        if release_below_m is not None and h_meas < release_below_m:
            status = "released_engaged"
            break
        contact = contact or f_ax > cfg.touch_n
        if h_meas <= cfg.bottom_tol_m and np.linalg.norm(f_filt) > 2 * cfg.push_n:
            status = "bottomed"  # hit the bottom hard, within the seat estimate's error: done, do not push on
            break
        # progress watch (stuck: in contact and no axial progress)
        if h_meas < best_h - cfg.stuck_progress_m:
            best_h, best_t = h_meas, t
        stuck = (contact and f_ax > 0.5 * cfg.search_push_n and t - best_t > cfg.stuck_s and not search
                 and spiral_t is None)
        if stuck:
            if h_meas <= cfg.bottom_tol_m:
                status = "bottomed"
                break
            # on the face it first meets (not yet in its entry's chamfer)
            on_top = -0.0005 < h_meas - contact_height_m < cfg.slow_zone_m and not wide_used
            if on_top and spiral_t is None:
                # stuck where it first meets the reference (a gear on its shaft's top, a shaft on the plate beside its
                # hole): off the entry, which a spiral finds; the tooth phase matters only at the mate's teeth
                spiral_t, spiral_h, spiral_r, wide_used = t, h_meas, cfg.spiral_radius_m, True
            elif yaw_search_rad and searched == 0.0:
                search = [("yaw", yaw_search_rad), ("yaw", -yaw_search_rad), ("yaw", 0.0)]
                searched = yaw_search_rad
            elif spiral_t is None and fine_left:
                spiral_t, spiral_h, spiral_r, fine_left = t, h_meas, cfg.fine_spiral_radius_m, False
            elif release_engaged_m is not None and h_meas < contact_height_m - release_engaged_m:
                status = "released_engaged"
                break
            else:
                status = "stuck"
                break
            best_t = t
        # axial admittance
        n_lat = float(np.linalg.norm(f_lat))
        near = any(abs(h - z) < cfg.slow_zone_m for z in (contact_height_m, *more_contacts_m))
        if near or h < cfg.slow_zone_m or max(f_ax, n_lat) > cfg.touch_n:
            speed = cfg.slow_speed_m_s
        else:
            speed = cfg.free_speed_m_s if h > contact_height_m else cfg.inside_speed_m_s
        # searching over the face it met (the wide spiral, and the fine one after it found the entry): light, and
        # without lateral compliance (see below)
        on_face = spiral_t is not None and wide_used
        push = cfg.spiral_push_n if on_face else cfg.search_push_n if (search or spiral_t is not None) else cfg.push_n
        if f_ax < cfg.touch_n:
            v_ax = -speed
        else:
            v_ax = float(np.clip(-cfg.k_axial_m_s_n * (push - f_ax), -speed, speed))
        # A part pinched sideways (held off the bore's axis, tilting in the fingers) is not pushed deeper
        # until the lateral admittance has relieved it, and backs off if it grows.
        if n_lat > cfg.lateral_hold_n:
            v_ax = max(v_ax, 0.0) if n_lat < 2 * cfg.lateral_hold_n else cfg.slow_speed_m_s
        h = max(h + v_ax * dt, -cfg.overtravel_m - 0.001)
        # lateral admittance
        # Full lateral admittance where the chamfers guide (around the first contact); inside the bore the
        # bore guides the part and a stiff loop only chatters against it (measured: growing 10-20 N
        # oscillations with a seated gear), so there it only slowly relieves what is left.
        k_lat = cfg.k_lateral_m_s_n if h > contact_height_m - cfg.slow_zone_m else cfg.k_lateral_inside_m_s_n
        # while spiralling over a flat face, the lateral force is the face's friction against the search's own motion:
        # complying with it would undo the search (measured: a shaft 3.5 mm beside its hole never got there)
        v_lat = np.zeros(3) if on_face else k_lat * f_lat
        nv = np.linalg.norm(v_lat)
        if nv > cfg.max_lateral_speed_m_s:
            v_lat *= cfg.max_lateral_speed_m_s / nv
        offset = offset + v_lat * dt
        no = np.linalg.norm(offset)
        if no > max_off:
            offset *= max_off / no
        spiral = np.zeros(3)
        if spiral_t is not None:  # Archimedean spiral about the compliant offset, in the plane ⟂ a
            s = (t - spiral_t) / (cfg.spiral_s if on_face else cfg.fine_spiral_s)
            e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(a, e1)
            ang = 2 * math.pi * (cfg.spiral_turns if on_face else cfg.fine_spiral_turns) * s
            spiral = spiral_r * min(s, 1.0) * (math.cos(ang) * e1 + math.sin(ang) * e2)
            if s >= 1.0 or h_meas < spiral_h - cfg.spiral_found_m:
                if s < 1.0 and spiral_r == cfg.spiral_radius_m:
                    fine_left = True  # on the entry's chamfer, maybe caught on its edge
                # done, or the entry is found (the part dropped onto the chamfer): stay where it is, the lateral
                # admittance takes over (going on around would drag the engaged part across the bore)
                offset = offset + (spiral if s < 1.0 else 0.0)
                max_off = max(max_off, float(np.linalg.norm(offset)))  # where it was found is allowed
                spiral, spiral_t, best_t = np.zeros(3), None, t
        if search:  # turn towards the next yaw of the tooth-phase search at a slow rate
            kind, target = search[0]
            step = cfg.yaw_speed_rad_s * dt
            if n_lat > 2 * cfg.lateral_hold_n:  # the teeth bind against the mate's: give up this direction
                target = yaw
            yaw = target if abs(target - yaw) <= step else yaw + math.copysign(step, target - yaw)
            if yaw == target:
                search.pop(0)
                best_t = t
        st = servo.tick(_pose(T_seat, a, p_axis_base, h, offset + spiral, yaw))
        if st == COLLISION:
            status = COLLISION
            break
        if st != OK:
            status = st
            break
    if status in ("seated", "bottomed"):  # press home briefly
        for _ in range(int(cfg.press_s / dt)):
            f_ax = float(monitor.force_base() @ a)
            h = max(h - float(np.clip(cfg.k_axial_m_s_n * (cfg.push_n - f_ax), -0.003, 0.003)) * dt,
                    -cfg.overtravel_m - 0.001)
            if servo.tick(_pose(T_seat, a, p_axis_base, h, offset, yaw)) == COLLISION:
                status = COLLISION
                break
    h_meas = float((servo.T_measured()[:3, 3] - T_seat[:3, 3]) @ a)
    return InsertResult(status, h_meas, peak, servo.robot.dt * (k + 1), searched,
                        float(np.linalg.norm(offset)))


def press_down(servo: Servo, monitor: ForceMonitor, T_base_tcp_end: np.ndarray, axis_base: np.ndarray,
               start_above_m: float, force_n: float = 6.0, speed_m_s: float = 0.002, hold_s: float = 0.3,
               timeout_s: float = 15.0) -> tuple[str, float]:
    """Push down along ``axis_base`` with the open fingertips, from ``start_above_m`` above ``T_base_tcp_end``
    (fingertips on the face of a seated part) until the axial contact force reaches ``force_n`` or the end
    pose is reached; hold there ``hold_s``. Returns (status, height of the TCP above the end pose): status
    "pressed" (force reached), "down" (end reached), "collision" or "timeout"."""
    a = np.asarray(axis_base, float) / np.linalg.norm(axis_base)
    T_end = np.asarray(T_base_tcp_end, float)
    dt = servo.robot.dt

    def at(height: float) -> np.ndarray:
        T = T_end.copy()
        T[:3, 3] += height * a
        return T

    h, status = float(start_above_m), "timeout"
    for _ in range(int(timeout_s / dt)):
        if float(monitor.force_base() @ a) >= force_n:
            status = "pressed"
            break
        h = max(h - speed_m_s * dt, 0.0)
        if servo.tick(at(h)) == COLLISION:
            return COLLISION, h
        if h == 0.0:
            status = "down"
            break
    for _ in range(int(hold_s / dt)):
        if servo.tick(at(h)) == COLLISION:
            return COLLISION, h
    return status, float((servo.T_measured()[:3, 3] - T_end[:3, 3]) @ a)
