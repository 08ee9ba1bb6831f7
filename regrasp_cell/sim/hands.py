"""The parallel grippers the simulated Panda can carry: the stock hand and a wide-stroke variant.

`HandKind.PANDA` is pybullet_data's franka_panda/panda.urdf as shipped (80 mm stroke).

`HandKind.PANDA_WIDE` is the same arm and hand with the finger travel raised to 70 mm per finger
(140 mm stroke, the stroke of a Robotiq 2F-140 class lab gripper). The installed data ships one
wider gripper, the Schunk WSG-50 (pybullet_data/gripper/wsg50_*.sdf, 110 mm), but only as SDF
free-floating grippers with their own one-motor chain and no mount on the Panda flange; carrying
it would change the tool frame, the finger joints and the gripper driver of every cell. The wide
variant keeps the Panda hand body (its palm is 205 mm long along the closing axis, so fingers
70 mm off centre still sit on it), the finger meshes, the tool frame and the joint indices: only
the prismatic limits change. It is a documented stand-in, not a model of a real product.
"""

from __future__ import annotations

import enum
import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pybullet_data

__all__ = ["HAND_SPECS", "HandKind", "HandSpec", "hand_spec", "hand_urdf_path"]

PANDA_URDF = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")


class HandKind(enum.StrEnum):
    """Which gripper the cell's arm carries (`SceneConfig.hand`)."""

    PANDA = "panda"
    PANDA_WIDE = "panda_wide"


@dataclass(frozen=True)
class HandSpec:
    """Stroke of a parallel gripper: `max_width_m` between the finger pads, fully open."""

    kind: HandKind
    max_width_m: float

    @property
    def finger_travel_m(self) -> float:
        """Travel of each of the two symmetric fingers (the prismatic joint's upper limit)."""
        return self.max_width_m / 2.0


HAND_SPECS: dict[HandKind, HandSpec] = {
    HandKind.PANDA: HandSpec(HandKind.PANDA, 0.08),
    HandKind.PANDA_WIDE: HandSpec(HandKind.PANDA_WIDE, 0.14),
}


def hand_spec(kind: str | HandKind) -> HandSpec:
    """The spec of `kind`; ValueError naming the field for an unknown hand."""
    try:
        return HAND_SPECS[HandKind(kind)]
    except ValueError:
        names = [k.value for k in HandKind]
        raise ValueError(f"hand must be one of {names}, got {kind!r}") from None


_FINGER_LIMIT = re.compile(
    r'(<joint name="panda_finger_joint[12]"[^>]*>.*?<limit [^>]*upper=")([0-9.]+)(")', re.S
)


def _wide_urdf_text(travel_m: float) -> str:
    """panda.urdf with absolute mesh paths and both finger joints' upper limit at `travel_m`."""
    text = Path(PANDA_URDF).read_text()
    meshes = os.path.join(os.path.dirname(PANDA_URDF), "meshes") + "/"
    text = text.replace("package://meshes/", meshes)
    text, n = _FINGER_LIMIT.subn(lambda m: f"{m.group(1)}{travel_m:.4f}{m.group(3)}", text)
    if n != 2:
        raise RuntimeError(f"panda.urdf: expected 2 finger joint limits, found {n}")
    return text


def hand_urdf_path(kind: str | HandKind) -> str:
    """Path of the arm-with-hand URDF for `kind` (the wide one is written once per content)."""
    spec = hand_spec(kind)
    if spec.kind is HandKind.PANDA:
        return PANDA_URDF
    text = _wide_urdf_text(spec.finger_travel_m)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / "regrasp_cell_hands"
    folder.mkdir(exist_ok=True)
    path = folder / f"panda_{spec.kind.value}_{digest}.urdf"
    if not path.exists():
        # another process may write the same file: write a private copy, then rename over
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".urdf")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return str(path)
