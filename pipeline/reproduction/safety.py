"""The wrist force watch (paper Sec. 4: FT-300s, 10 N): never blind, and the stop it makes.

    >>> mon = ForceMonitor(robot, threshold_n=10.0, clock=lambda: cell.t_s)   # watches from here on
    >>> mon.rebase("transport")      # tare on the present load: the reference the change is measured from
    >>> servo.line(T, 0.1)           # every control period of any motion, wait or hold is read and judged
    >>> mon.hit, mon.stops[-1].latency_s
    >>> plot_force_trace(mon.trace, "runs/x/exec/case0_gear1_force.png", threshold_n=10.0)

The monitored quantity is the paper's: the change of the external force on the end effector relative to
its value after the grasp (``rebase``), ‖f(t) − f_ref‖ in newtons, f being the robot's own wrist reading
(``robot.wrist_force()``: the simulated UR5's contact sum here, a real arm's sensor behind the same call). The
watch is a control hook of the robot: it reads the sensor at the end of **every** control period, whatever is
stepping the world (an arm
motion, the fingers opening or closing, an observation's hold, the settling between procedures), so no
interval goes unwatched; the trace records every reading with the phase and whether the watch was armed.

A contact is a change over ``threshold_n`` (10 N) in ``confirm`` consecutive fresh readings (rigid simulated
contacts give one- or two-period impulses of 10–15 N when gear teeth or a chamfer engage; a sensor slower than
the control rate repeats a sample, which confirms nothing), or a single reading over ``hard_limit_n`` (15 N):
the debounce never holds back a reaction past 15 N. A sensor on the flange also feels the gripper's inertia
(1 kg braking at 10 m/s² reads 10 N): the watch removes it, from the TCP's measured acceleration and the robot's
``tool_mass_kg``. The watch stops
the arm and the fingers itself, in the period of that reading (the stop command acts from the next
physics step), and latches ``hit``: every motion and gripper loop polls it and returns. A re-tare is a
reading too: one asked for while the change exceeds the threshold would hide a contact, so it stops
instead (tests/reproduction/test_safety.py).

During the reaction (:meth:`begin_reaction` … :meth:`end_reaction`) backing off relieves the contact; the
same rule, measured from the larger of the reading that stopped the arm and the lowest since the
reaction's move began, tells a contact made worse or a new one, which stops that move too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline import geometry as G

COLLISION_THRESHOLD_N = 10.0
HARD_LIMIT_N = 15.0


def external_force(robot) -> np.ndarray:
    """The wrist force (3,) N in the sensor frame, payload tared: the robot's own reading,
    :meth:`UR5Robot.wrist_force <pipeline.sim.robot.UR5Robot.wrist_force>` (kept for callers of this name)."""
    return robot.wrist_force()


@dataclass
class Stop:
    """One stop of the watch: when, in which phase, how hard, how fast."""

    phase: str
    t_s: float  # the control period in which the watch stopped the arm
    first_over_s: float  # the first reading of this contact over the threshold
    trigger_n: float  # |Δf| of the reading that stopped the arm
    peak_n: float  # the largest |Δf| from the first reading over the threshold to the end of the reaction
    reaction: str = ""
    relieved: bool | None = None  # the contact was relieved by the reaction (|Δf| back under the threshold)
    tcp_m: list | None = None  # where the TCP was at the stop (base frame)
    backed_off_m: float | None = None  # how far the reaction took the TCP from there
    gap_after_m: float | None = None  # the fingers' gap after the reaction
    by: str = "wrist force"  # what stopped the arm: this watch, or the arm's own protective stop (and where)

    @property
    def latency_s(self) -> float:
        """From the first reading over the threshold to the stop (0: stopped at that very reading)."""
        return self.t_s - self.first_over_s

    def to_json(self) -> dict:
        return {"phase": self.phase, "by": self.by, "t_s": round(self.t_s, 4), "latency_s": round(self.latency_s, 4),
                "trigger_n": round(self.trigger_n, 2), "peak_n": round(self.peak_n, 2), "reaction": self.reaction,
                "relieved": self.relieved,
                "backed_off_mm": None if self.backed_off_m is None else round(1e3 * self.backed_off_m, 1),
                "gap_after_mm": None if self.gap_after_m is None else round(1e3 * self.gap_after_m, 1)}


@dataclass
class ForceTrace:
    t_s: list[float] = field(default_factory=list)
    delta_n: list[float] = field(default_factory=list)  # ‖f − f_ref‖
    force_n: list[list[float]] = field(default_factory=list)  # f in the sensor frame (3,)
    phase: list[str] = field(default_factory=list)
    watched: list[bool] = field(default_factory=list)  # the watch was armed for this reading
    tcp_m: list[list[float]] = field(default_factory=list)  # T_base_tcp translation at the reading (FK of the joints)

    def peak(self, phase: str | None = None) -> float:
        vals = [d for d, p in zip(self.delta_n, self.phase) if phase is None or p == phase]
        return float(max(vals)) if vals else 0.0

    def unwatched(self, dt: float) -> tuple[float, float]:
        """(seconds, largest |Δf|) not watched: readings taken while the watch was not armed, and control periods
        with no reading at all (a gap of more than 1.5 periods between readings; the reading after the gap counts
        as unwatched, it is the first look at what happened in it)."""
        t = np.asarray(self.t_s)
        d = np.asarray(self.delta_n)
        blind = ~np.asarray(self.watched, bool) if len(t) else np.zeros(0, bool)
        seconds = float(blind.sum() * dt)
        if len(t) > 1:
            gaps = np.diff(t) - dt
            late = gaps > 0.5 * dt
            seconds += float(gaps[late].sum())
            blind[1:] |= late
        return seconds, float(d[blind].max()) if blind.any() else 0.0


class ForceMonitor:
    """The always-on watch of the wrist F/T sensor of a :class:`~pipeline.sim.robot.UR5Robot` (see the module)."""

    def __init__(self, robot, threshold_n: float = COLLISION_THRESHOLD_N, clock=None, confirm: int = 3,
                 hard_limit_n: float = HARD_LIMIT_N):
        if threshold_n <= 0:
            raise ValueError(f"threshold_n must be positive, got {threshold_n}")
        if hard_limit_n < threshold_n:
            raise ValueError(f"hard_limit_n ({hard_limit_n}) must not be below threshold_n ({threshold_n})")
        self.robot = robot
        self.threshold_n = float(threshold_n)
        self.hard_limit_n = float(hard_limit_n)
        self.clock = clock or (lambda: 0.0)
        self.f_ref = np.zeros(3)
        self.trace = ForceTrace()
        self.stops: list[Stop] = []
        self.phase = "idle"
        self.tripped: str | None = None  # phase of the first stop since new_log()
        self.hit = False  # latched by a stop; cleared by a reaction that relieves the contact
        self.armed = True
        self.last_delta_n = 0.0
        self.last_force_n = np.zeros(3)
        # 3 readings at 120 Hz: 25 ms, about three samples of an FT-300s at 100 Hz.
        self.confirm = max(1, int(confirm))
        self._over = 0
        self._first_over = 0.0
        self._reacting = False
        self._reacting_to = 0
        self._relief = 0.0
        self._q_now: np.ndarray | None = None  # the measured joints at the last reading
        self._raw: np.ndarray | None = None  # the sensor's last reading as it came
        self._p_hist: list[np.ndarray] = []  # the TCP's last three measured positions (the tool's acceleration)
        self._inertia = np.zeros(3)  # the tool's inertial push in the sensor's last fresh sample (sensor frame)
        self._R_tare: np.ndarray | None = None  # the sensor's orientation (base frame) at the last tare
        # the mass below the wrist sensor whose inertia its readings hold (0: a sensor that does not feel it)
        self.tool_mass_kg = float(getattr(robot, "tool_mass_kg", 0.0) or 0.0)
        self._q_before: np.ndarray | None = None  # … and one control period before it
        old = getattr(robot, "force_watch", None)  # one watch per robot: a new controller replaces the old one's
        if old is not None:
            old.detach()
        robot.force_watch = self
        robot.add_control_hook(self._on_period)

    def detach(self) -> None:
        self.robot.remove_control_hook(self._on_period)

    def new_log(self) -> None:
        """A fresh trace and list of stops (per procedure)."""
        self.trace, self.stops, self.tripped = ForceTrace(), [], None

    def set_phase(self, phase: str) -> None:
        self.phase = phase

    # ------------------------------------------------------------------ every control period
    def _on_period(self) -> None:
        q = self.robot.joint_positions()
        self._q_before, self._q_now = (q if self._q_now is None else self._q_now), q
        raw = self.robot.wrist_force()
        # a sensor slower than the control rate (an FT-300 at 100 Hz, read at 120-500 Hz) repeats its last sample:
        # a repeat is no new evidence of a contact (it does not count towards ``confirm``)
        fresh = self._raw is None or not np.array_equal(raw, self._raw)
        self._raw = raw
        p_tcp = self.robot.fk(q)[:3, 3]
        R = self.robot.R_base_sensor() if self.tool_mass_kg > 0 else None  # the sensor's turn (a tool it feels)
        f = self._without_tool_weight_turned(self._without_tool_inertia(raw, p_tcp, fresh, R), R)
        d = float(np.linalg.norm(f - self.f_ref))
        self.last_force_n, self.last_delta_n = f, d
        t = float(self.clock())
        tr = self.trace
        tr.t_s.append(t)
        tr.delta_n.append(d)
        tr.force_n.append(f.tolist())
        tr.phase.append(self.phase)
        tr.watched.append(self.armed)
        tr.tcp_m.append(p_tcp.tolist())
        if not self.armed:
            return
        if self.hit:  # stopped: the contact's peak, until the reaction relieves it
            self.stops[-1].peak_n = max(self.stops[-1].peak_n, d)
            return
        base, phase = 0.0, self.phase
        if self._reacting:  # backing off relieves the contact: only worse than at the stop, or a new contact
            # after it was relieved, stops a reaction's move (a rigid contact's readings swing by more than 10 N)
            self.stops[-1].peak_n = max(self.stops[-1].peak_n, d)
            self._relief = min(self._relief, d)
            base, phase = max(self._relief, self.stops[self._reacting_to].trigger_n), "reaction"
        if d > base + self.threshold_n:
            if self._over == 0:
                self._first_over = t
            self._over += 1 if fresh or self._over == 0 else 0
        else:
            self._over = 0
        if d > base + self.hard_limit_n or self._over >= self.confirm:
            self._stop(d, t, phase)

    def _without_tool_inertia(self, f: np.ndarray, p_tcp: np.ndarray, fresh: bool,
                              R_base_sensor: np.ndarray | None) -> np.ndarray:
        """The reading less the tool's inertia: a sensor on the flange feels the mass below it (``tool_mass_kg``,
        the gripper) push with −m·a as the arm accelerates (1 kg braking at 10 m/s² reads 10 N). ``a`` is the
        TCP's acceleration from its last three measured positions (one control period apart), taken when the
        sensor's sample is fresh and kept while it repeats that sample; a grasped part's own inertia is not
        removed (0.2 kg at most here). Pinned by
        tests/sim/test_ft_sensor.py::test_the_tools_inertia_is_no_contact_but_a_push_still_is."""
        h = self._p_hist
        h.append(np.asarray(p_tcp, float))
        if len(h) > 3:
            h.pop(0)
        if R_base_sensor is None or len(h) < 3:
            return f
        if fresh:
            a = (h[2] - 2 * h[1] + h[0]) / self.robot.dt ** 2
            self._inertia = self.tool_mass_kg * (R_base_sensor.T @ a)
        return f + self._inertia

    def _without_tool_weight_turned(self, f: np.ndarray, R_base_sensor: np.ndarray | None) -> np.ndarray:
        """The reading less what the tool's weight does when it turns: a tare zeroes the gripper's weight as the
        sensor saw it then (``_R_tare``); tilted since, the same weight pulls along other sensor axes, m·g·sin θ
        (1 kg tilted 10° to hold a part the camera sees leaning in the pads: 1.7 N, which the insertion's lateral
        compliance followed to its 3 mm limit, beside the hole). The held part's own weight is not turned (0.2 kg
        at most: 0.3 N at 10°). Pinned by
        tests/sim/test_ft_sensor.py::test_a_tilted_tools_weight_is_no_contact_but_a_push_still_is."""
        if R_base_sensor is None or self._R_tare is None:
            return f
        return f - (R_base_sensor.T - self._R_tare.T) @ (self.tool_mass_kg * G.GRAVITY)

    def _stop(self, d: float, t: float, phase: str) -> None:
        """Stop the arm and the fingers, now; latch ``hit``. The arm is sent back to where it was one period
        before (at most a millimetre or so at the speeds here): held where the contact is, a stiff position-
        controlled arm goes on pressing into it."""
        self.robot.command_joints(self.robot.joint_positions() if self._q_before is None else self._q_before)
        self.robot.hold_fingers()
        self.hit = True
        self._over = 0
        self.stops.append(Stop(phase, t, self._first_over, d, d, tcp_m=self.robot.fk()[:3, 3].tolist()))
        if self.tripped is None:
            self.tripped = phase

    # ------------------------------------------------------------------ used by the controller
    def declare_stop(self, phase: str | None = None) -> None:
        """A contact the controller found itself (the fingers stalled short of where they were sent): stop and
        latch as for a force over the threshold."""
        if not self.hit:
            self._first_over = float(self.clock())
            self._stop(self.last_delta_n, self._first_over, phase or self.phase)

    def protective_stop(self, force_n: float | None, where: str) -> None:
        """Log a stop the arm's own safety system made (a contact on a link this watch does not feel), so that its
        reaction (:meth:`begin_reaction` … :meth:`end_reaction`) is reported like the watch's own stops."""
        t = float(self.clock())
        f = float("nan") if force_n is None else float(force_n)
        self.stops.append(Stop(self.phase, t, t, f, f, tcp_m=self.robot.fk()[:3, 3].tolist(),
                               by=f"protective stop ({where})" if where else "protective stop"))
        if self.tripped is None:
            self.tripped = self.phase

    def check(self) -> bool:
        """True while a stop is latched (the readings are taken by the control hook, every period)."""
        return self.hit

    def rebase(self, phase: str | None = None) -> bool:
        """Tare the sensor on the present load (payload included) and measure changes from here. Refused while the
        change exceeds the threshold (a tare would hide a contact): that is a stop, and False is returned."""
        if phase is not None:
            self.phase = phase
        if self.hit:
            return False
        if self.armed and self.last_delta_n > self.threshold_n:
            self._first_over = float(self.clock())
            self._stop(self.last_delta_n, self._first_over, self.phase)
            return False
        self.robot.tare()
        self._R_tare = self.robot.R_base_sensor() if self.tool_mass_kg > 0 else None
        self.f_ref = self.robot.wrist_force()
        self.last_delta_n, self.last_force_n = 0.0, self.f_ref
        self._over = 0
        return True

    def begin_reaction(self) -> None:
        """Allow the moves of a reaction: the latch is lifted, and a move that raises the change by more than the
        threshold above its lowest since now stops again."""
        if not self._reacting:
            self._reacting_to = len(self.stops) - 1  # the stop this reaction answers
        self.hit, self._reacting, self._relief, self._over = False, True, self.last_delta_n, 0

    def end_reaction(self, what: str) -> bool:
        """End of the reaction: True if the contact is relieved (|Δf| within the threshold of the reference); else
        the stop stays latched and no motion runs until someone clears the cell."""
        self._reacting = False
        relieved = self.last_delta_n <= self.threshold_n
        for k, st in enumerate(self.stops[max(0, self._reacting_to):]):  # the stop answered, and any during it
            st.reaction, st.relieved = (what if k == 0 else "during the reaction to the stop before"), relieved
            st.backed_off_m = float(np.linalg.norm(self.robot.fk()[:3, 3] - np.asarray(st.tcp_m)))
            st.gap_after_m = self.robot.finger_gap_m()
        self.hit = not relieved
        self._over = 0
        return relieved

    def force_base(self) -> np.ndarray:
        """The last force change f − f_ref (3,) expressed in the robot base frame."""
        return self.robot.R_base_sensor() @ (self.last_force_n - self.f_ref)


def plot_force_trace(trace: ForceTrace, path: Path, threshold_n: float = COLLISION_THRESHOLD_N,
                     title: str = "", stops: list[Stop] | None = None, hard_limit_n: float = HARD_LIMIT_N) -> Path:
    """PNG of |Δf| over time with the threshold, the 15 N limit, the phases shaded (every reading has one) and
    each stop of the watch marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.asarray(trace.t_s)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    if len(t):
        f = np.asarray(trace.force_n)
        ax.plot(t, trace.delta_n, "k-", lw=1.2, label="|Δf| (N)")
        for k, c in zip(range(3), "rgb"):
            ax.plot(t, f[:, k], c + "-", lw=0.6, alpha=0.6, label=f"f_{'xyz'[k]} (N)")
        start = 0
        for i in range(1, len(t) + 1):
            if i == len(t) or trace.phase[i] != trace.phase[start]:
                ax.axvspan(t[start], t[i - 1], alpha=0.07 * (1 + (start % 2)), color="tab:blue")
                ax.text(0.5 * (t[start] + t[i - 1]), threshold_n * 1.15, trace.phase[start], ha="center",
                        fontsize=6, rotation=90)
                start = i
    ax.axhline(threshold_n, color="tab:red", ls="--", lw=1, label=f"threshold {threshold_n:g} N")
    ax.axhline(hard_limit_n, color="tab:red", ls=":", lw=1, label=f"no debounce above {hard_limit_n:g} N")
    for k, st in enumerate(stops or []):
        ax.axvline(st.t_s, color="tab:red", lw=1.2, alpha=0.8, label="stop" if k == 0 else None)
        ax.annotate(f"stop ({st.phase}) {st.trigger_n:.0f} N", (st.t_s, threshold_n), fontsize=6, color="tab:red",
                    rotation=90, va="bottom", ha="right")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("force (N)")
    ax.set_title(title or "wrist force")
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
