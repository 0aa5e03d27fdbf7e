"""Settings of the synthetic detector dataset (one dataclass, validated) and the CLI's parsers.

    >>> cfg = SynthConfig(images=4000, seed=1, width=640, height=480)
    >>> parse_shard("1/4")   # → (1, 4): this run writes the images i with i % 4 == 1
    >>> parse_size("320x240")
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import UserError
from pipeline.product import DETECTOR_CLASSES

# COCO ids 1..8: the detector's classes (one definition for the dataset and the model that learns from it)
CLASS_NAMES = DETECTOR_CLASSES


@dataclass
class SynthConfig:
    """One dataset. Image ``i`` draws all its randomness from ``np.random.default_rng([seed, i])``."""

    images: int = 100
    seed: int = 0
    width: int = 640
    height: int = 480
    workers: int = 1
    shard: tuple[int, int] = (0, 1)  # (i, n): only the images j with j % n == i
    # An annotation is kept if at least this fraction of the part's own pixels (the part rendered
    # alone, unoccluded, in the same camera, cropped by the image border) is visible ...
    min_visible_fraction: float = 0.3
    min_visible_px: int = 20  # ... and it has at least this many visible pixels (at 640x480; scaled by area)
    # Scene probabilities
    p_robot: float = 0.3  # the UR5 + gripper in view (as during execution)
    p_robot_holds: float = 0.4  # given the robot: a part in its gripper
    p_hand: float = 0.6  # the demonstrator's hand in view
    p_hand_holds: float = 0.35  # given the hand: it holds a part in the air
    p_assembled: float = 0.45  # some parts already mounted (baseplate/shaft stacks, as in the demo's end frames)
    p_all_parts: float = 0.45  # all seven parts (else a random subset)
    p_table_pattern: float = 0.35  # stripes or a checkerboard on the table (else a plain colour)
    max_distractors: int = 8
    physics_hz: float = 240.0
    settle_steps: tuple[int, int] = (60, 200)  # physics steps after the drop (0.25-0.8 s: some still falling)
    reconnect_every: int = 200  # fresh PyBullet client every N images (the EGL plugin leaks a little per reset)
    contact_sheet_images: int = 12

    def __post_init__(self) -> None:
        if self.images <= 0:
            raise UserError(f"--images must be positive, got {self.images}")
        if self.workers <= 0:
            raise UserError(f"--workers must be positive, got {self.workers}")
        if self.width < 32 or self.height < 32:
            raise UserError(f"image size must be at least 32x32, got {self.width}x{self.height}")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise UserError(f"--shard must be i/n with 0 <= i < n, got {i}/{n}")
        for name in ("p_robot", "p_robot_holds", "p_hand", "p_hand_holds", "p_assembled", "p_all_parts",
                     "p_table_pattern"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"{name.replace('_', '-')} must lie in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise UserError(f"min_visible_fraction must lie in [0, 1], got {self.min_visible_fraction}")

    @property
    def indices(self) -> list[int]:
        """The global image indices this run writes (its shard)."""
        i, n = self.shard
        return list(range(i, self.images, n))

    @property
    def min_px(self) -> int:
        """The visible-pixel minimum at this image size."""
        return max(1, round(self.min_visible_px * self.width * self.height / (640 * 480)))


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"i/n"`` → (i, n); None → (0, 1)."""
    if text is None:
        return (0, 1)
    try:
        a, b = text.split("/")
        i, n = int(a), int(b)
    except ValueError:
        raise UserError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise UserError(f"--shard must be i/n with 0 <= i < n, got {text!r}")
    return (i, n)


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` → (W, H)."""
    try:
        a, b = text.lower().split("x")
        w, h = int(a), int(b)
    except ValueError:
        raise UserError(f"--size must look like WxH (e.g. 640x480), got {text!r}") from None
    if w < 32 or h < 32:
        raise UserError(f"--size must be at least 32x32, got {text!r}")
    return (w, h)
