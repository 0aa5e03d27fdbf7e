"""The simulated UR5's own protective stop: a contact anywhere on the arm that pushes harder than the safety
configuration allows stops it, as a real UR's safety system does from its joint torques.

    stopped  when  max over the arm's links l of ‖Σ_{contacts c on l} f_n,c · n_c‖ > force_limit_n

- **What a UR does**: its controller compares every joint's torque with what its dynamic model expects and stops
  the arm when the force that the difference means exceeds the safety configuration's force limit (PolyScope's
  "Force", 150 N in its Normal mode, 120 N in Reduced). That covers a contact on any link, which the wrist sensor
  never feels (a forearm swinging into a person or a fixture).
- **The estimate here**: the simulator knows each contact's link and force, so the force the controller would
  infer is the contact force itself: the vector sum of the contact normal forces on each link (friction, at most
  μ of it, is left out), exact where a real arm's estimate has model error.
- **The tool's links are the wrist sensor's** (gripper base, fingers, pads): what touches them is felt by the F/T
  sensor, and the 10 N watch (``pipeline.reproduction.safety``) stops it long before a UR's TCP force limit. The
  simulator's rigid contacts give one-period impulses of hundreds of newtons when the tool hits something fast
  (a real contact spreads the same impulse over milliseconds, and the watch acts first); counted here, they would
  have the simulated arm protective-stop where a real one's watch has already stopped it.
- **Latched**: the arm is held (powered, a stop of category 2) where it was one control period before the stop
  (held where the contact is, a stiff position-controlled arm would go on pressing into it), new joint and finger
  targets are ignored, and every control period raises :class:`~pipeline.reproduction.hardware.ProtectiveStop`
  until it is unlocked; a UR's controller refuses the unlock for ``unlock_after_s`` (5 s) after the stop.

``UR5Robot`` checks it at the end of every control period when ``RobotConfig.protective_stop`` is set (the
default); tests/sim/test_protective_stop.py pins the stop, the latch and the unlock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ProtectiveStopConfig:
    force_limit_n: float = 150.0  # a UR's safety "Force" limit, Normal mode
    unlock_after_s: float = 5.0  # the controller accepts an unlock this long after the stop

    def __post_init__(self) -> None:
        if self.force_limit_n <= 0 or self.unlock_after_s < 0:
            raise ValueError("force_limit_n must be positive and unlock_after_s >= 0")


def largest_link_force(rows: list, arm_links: dict[int, str]) -> tuple[float, str]:
    """The largest net normal force (N) on one of ``arm_links`` (index → name) and that link's name, from the
    robot's contact rows (``p.getContactPoints(bodyA=robot)``: link index c[3], normal on B towards A c[7], normal
    force c[9]); contacts on other links (the tool's) are left out."""
    sums: dict[str, np.ndarray] = {}
    for c in rows:
        if c[3] in arm_links:
            name = arm_links[c[3]]
            sums[name] = sums.get(name, np.zeros(3)) + c[9] * np.asarray(c[7])
    if not sums:
        return 0.0, ""
    name, f = max(sums.items(), key=lambda kv: float(kv[1] @ kv[1]))
    return float(np.linalg.norm(f)), name
