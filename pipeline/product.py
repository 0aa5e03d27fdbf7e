"""The product: the seven parts, their CAD files and the assembly specification.

    >>> from pipeline.product import load_assembly
    >>> spec = load_assembly()
    >>> spec.parts["gear1"].reference, spec.default_order[0]
    ('shaft1', 'gear0')

Reads ``assets/cad/assembly.json`` (written by ``assets/cad/generate.py``) into typed objects.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CAD_DIR = ROOT / "assets" / "cad"
PART_NAMES = ("baseplate", "shaft1", "shaft2", "gear0", "gear1", "gear2", "gear3")
# What the detector finds (COCO ids 1..8 in this order): the seven parts, then the demonstrator's hand.
DETECTOR_CLASSES: tuple[str, ...] = (*PART_NAMES, "hand")


class UnknownPartError(ValueError):
    """A part name that is not one of :data:`PART_NAMES`."""


def check_part(name: str) -> str:
    if name not in PART_NAMES:
        raise UnknownPartError(f"unknown part {name!r}; valid parts: {', '.join(PART_NAMES)}")
    return name


@dataclass(frozen=True)
class PartSpec:
    name: str
    reference: str | None  # the part it mounts on (None for the baseplate)
    T_ref_part: np.ndarray | None  # mounted pose of this part in its reference's frame, (4, 4)
    teeth: int | None = None
    meshes_with: str | None = None  # the gear whose teeth this gear's teeth must mesh with
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)

    @property
    def urdf(self) -> Path:
        return CAD_DIR / f"{self.name}.urdf"

    @property
    def mesh(self) -> Path:
        return CAD_DIR / f"{self.name}.obj"


@dataclass(frozen=True)
class AssemblySpec:
    parts: dict[str, PartSpec]
    default_order: tuple[str, ...]
    assembly_axis: np.ndarray
    clearances_m: dict[str, float]
    gear_module_m: float

    def T_base_part_mounted(self, name: str) -> np.ndarray:
        """Mounted pose of ``name`` in the baseplate frame (chain of mounted poses)."""
        T = np.eye(4)
        while name != "baseplate":
            spec = self.parts[name]
            T = spec.T_ref_part @ T
            name = spec.reference
        return T

    @property
    def axles(self) -> frozenset[str]:
        """Parts that gears are mounted on by their bore (a shaft): whatever goes on one sits on its axis, the
        +Z axis of its frame. From the mounting tree (a gear's reference other than the baseplate's peg)."""
        return frozenset(p.reference for p in self.parts.values()
                         if p.teeth and p.reference and p.reference != "baseplate")

    def rests_on(self, name: str) -> str | None:
        """The part that ``name`` sits on when mounted on its reference's axis above another part of the same
        reference (gear3 on shaft2 rests on gear2: mounted one gear thickness higher on the same axis), else
        None. Two parts share an axis when their mounted origins are within 1 mm across it; pinned by
        tests/assets/test_cad.py::test_a_gear_resting_on_another_comes_after_it."""
        part = self.parts[name]
        if part.reference is None:
            return None
        below = []
        for other in self.parts.values():
            if other.name == name or other.reference != part.reference:
                continue
            d = other.T_ref_part[:3, 3] - part.T_ref_part[:3, 3]
            if np.hypot(d[0], d[1]) < 1e-3 and d[2] < 0:
                below.append((d[2], other.name))
        return max(below)[1] if below else None

    def check_order(self, order: list[str] | tuple[str, ...]) -> None:
        """Raise ``ValueError`` unless ``order`` mounts every non-base part once, each after its
        reference (e.g. a gear before its shaft is refused) and after the part it rests on (gear3 on gear2)."""
        for name in order:
            check_part(name)
        movable = [p for p in PART_NAMES if p != "baseplate"]
        if sorted(order) != sorted(movable):
            missing = sorted(set(movable) - set(order))
            dup = sorted({p for p in order if list(order).count(p) > 1})
            raise ValueError(f"order must contain each of {', '.join(movable)} once"
                             + (f"; missing {', '.join(missing)}" if missing else "")
                             + (f"; repeated {', '.join(dup)}" if dup else ""))
        placed = {"baseplate"}
        for name in order:
            ref = self.parts[name].reference
            if ref not in placed:
                raise ValueError(f"order mounts {name} before its reference {ref}")
            under = self.rests_on(name)
            if under is not None and under not in placed:
                raise ValueError(f"order mounts {name} before {under}, which it rests on")
            if self.parts[name].meshes_with and self.parts[name].meshes_with not in placed:
                raise ValueError(f"order mounts {name} before {self.parts[name].meshes_with}, "
                                 f"which it must mesh with")
            placed.add(name)


@lru_cache(maxsize=4)
def load_assembly(path: Path | str = CAD_DIR / "assembly.json") -> AssemblySpec:
    raw = json.loads(Path(path).read_text())
    parts = {}
    for name, p in raw["parts"].items():
        T = None if p.get("T_ref_part") is None else np.array(p["T_ref_part"], dtype=float)
        parts[name] = PartSpec(name=name, reference=p.get("reference"), T_ref_part=T,
                               teeth=p.get("teeth"), meshes_with=p.get("meshes_with"),
                               rgba=tuple(raw.get("colours_rgba", {}).get(name, (0.5, 0.5, 0.5, 1.0))))
    return AssemblySpec(parts=parts, default_order=tuple(raw["default_order"]),
                        assembly_axis=np.array(raw["assembly_axis"], float),
                        clearances_m=dict(raw["clearances_m"]), gear_module_m=float(raw["gear_module_m"]))


def yaw_period(name: str) -> float:
    """Rotational symmetry of a part about its +Z axis: 2π/teeth for gears, 0 for the axles (shafts:
    continuous), 2π for the baseplate (none)."""
    spec = load_assembly()
    part = spec.parts[name]
    if part.teeth:
        return 2 * np.pi / part.teeth
    return 0.0 if name in spec.axles else 2 * np.pi


def meshing_yaw(spec: AssemblySpec, name: str, T_base_mate: np.ndarray) -> float:
    """Yaw (about the baseplate's Z) at which gear ``name`` meshes with its mating gear, given the
    mate's actual pose in the baseplate frame, modulo this gear's tooth pitch 2π/z.

    The nominal mounted yaws of assembly.json mesh; if the mate has turned by δ from its nominal
    yaw, this gear must turn by −δ·z_mate/z (external gears turn opposite, at the tooth ratio).
    """
    part = spec.parts[name]
    if part.meshes_with is None:
        raise ValueError(f"{name} does not mesh with another gear")
    mate = spec.parts[part.meshes_with]
    R_nom_mate = spec.T_base_part_mounted(mate.name)[:3, :3]
    R_rel = R_nom_mate.T @ np.asarray(T_base_mate, float)[:3, :3]
    delta = float(np.arctan2(R_rel[1, 0], R_rel[0, 0]))
    R_nom = spec.T_base_part_mounted(name)[:3, :3]
    yaw_nom = float(np.arctan2(R_nom[1, 0], R_nom[0, 0]))
    return (yaw_nom - delta * mate.teeth / part.teeth) % (2 * np.pi / part.teeth)


def nearest_congruent(angle: float, base: float, period: float) -> float:
    """The angle ≡ ``base`` (mod ``period``) nearest to ``angle``."""
    return base + period * round((angle - base) / period)
