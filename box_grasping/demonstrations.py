"""Section III protocol of paper 002: the sample boxes, the grasps and the demonstration record.

56 boxes: every cuboid with edges from {15, 30, 45, 60, 75, 90} mm up to reordering of its edges,
i.e. the multisets of size 3 of 6 values, C(6 + 3 - 1, 3) = 56 (the smallest a 15 mm cube, the
largest a 90 mm cube, as the paper says).  Grasps: on each distinct face of a box (faces
equal under the box's symmetry counted once) one grasp along the short side and one along the
other side; a square face has a single one.  That gives 3 x 2 grasps for the 20 boxes with three
distinct edges, 2 + 1 for the 30 with two equal edges and 1 for the 6 cubes: 120 + 90 + 6 = 216;
three repetitions: 648 demonstrations, the paper's count.

Box frame: origin at the box centre, axes along its edges, `box_dims_m` the edge lengths along
x, y, z (the protocol lists them in decreasing order).  The hand pose is T_box_hand of the
gripper's TCP frame (see box_grasping.candidates for the hand axes).  `source` labels where a record
comes from: "human_mocap" (tracked real demonstrations), "synthetic_sim" (the scripted
demonstrator in the simulator), "synthetic_model" (`synthetic_demonstrations`, a parametric
stand-in used by tests and benchmarks).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.candidates import face_frame, pose_from_vector, tree_input

__all__ = [
    "EDGE_VALUES_MM",
    "SOURCES",
    "DemoSpec",
    "Demonstration",
    "load_demonstrations",
    "protocol",
    "protocol_boxes",
    "protocol_grasps",
    "save_demonstrations",
    "synthetic_demonstrations",
]

EDGE_VALUES_MM = (15, 30, 45, 60, 75, 90)
SOURCES = ("human_mocap", "synthetic_sim", "synthetic_model")


def protocol_boxes(edges_mm: tuple[int, ...] = EDGE_VALUES_MM) -> list[tuple[int, int, int]]:
    """The sample boxes as edge triples in mm, decreasing (56 for the paper's six values)."""
    values = sorted(set(edges_mm), reverse=True)
    return [tuple(c) for c in itertools.combinations_with_replacement(values, 3)]


@dataclass(frozen=True)
class DemoSpec:
    """One item of the protocol: grasp `side` on `face` of box `box_dims_mm`, repetition k."""

    box_dims_mm: tuple[int, int, int]
    face: str
    side: str
    repetition: int = 0


def protocol_grasps(box_dims_mm: tuple[int, int, int]) -> list[DemoSpec]:
    """The distinct (face, side) grasps of one box: its faces up to symmetry, two sides each."""
    dims = tuple(box_dims_mm)
    seen: set[tuple] = set()
    out: list[DemoSpec] = []
    for face in ("+z", "+y", "+x"):
        a = "xyz".index(face[1])
        in_face = sorted(dims[i] for i in range(3) if i != a)
        key = (tuple(in_face), dims[a])
        if key in seen:
            continue
        seen.add(key)
        sides = ("short",) if in_face[0] == in_face[1] else ("short", "other")
        out.extend(DemoSpec(dims, face, s) for s in sides)
    return out


def protocol(repetitions: int = 3, edges_mm: tuple[int, ...] = EDGE_VALUES_MM) -> list[DemoSpec]:
    """The whole protocol in acquisition order (648 items for the defaults)."""
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    return [
        DemoSpec(g.box_dims_mm, g.face, g.side, k)
        for box in protocol_boxes(edges_mm)
        for g in protocol_grasps(box)
        for k in range(repetitions)
    ]


@dataclass(frozen=True)
class Demonstration:
    """One demonstration: the hand (TCP) pose in the box frame, the box and the outcome."""

    box_dims_m: tuple[float, float, float]
    face: str
    side: str
    T_box_hand: tuple[tuple[float, ...], ...]
    success: bool
    source: str
    repetition: int = 0
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        dims = np.asarray(self.box_dims_m, dtype=float)
        if dims.shape != (3,) or not (np.isfinite(dims).all() and (dims > 0).all()):
            raise ValueError(f"box_dims_m must be 3 positive lengths, got {self.box_dims_m!r}")
        T = np.asarray(self.T_box_hand, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_box_hand must be a finite 4x4, got shape {T.shape}")
        if np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-6 or np.linalg.det(T[:3, :3]) < 0:
            raise ValueError("T_box_hand rotation block is not a rotation")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        tree_input(dims, self.face, self.side)  # validates face and side
        object.__setattr__(self, "box_dims_m", tuple(float(d) for d in dims))
        object.__setattr__(self, "T_box_hand", tuple(tuple(float(v) for v in r) for r in T))

    @property
    def T(self) -> np.ndarray:  # noqa: N802 (T_box_hand as an array)
        return np.asarray(self.T_box_hand, dtype=float)

    @classmethod
    def from_world_poses(
        cls, T_world_box: np.ndarray, T_world_hand: np.ndarray, box_dims_m, face: str,
        side: str, *, success: bool, source: str, repetition: int = 0, meta: dict | None = None,
    ) -> Demonstration:
        """Record from tracked poses (e.g. motion capture): stores T_box_hand."""
        T_box_hand = np.linalg.inv(np.asarray(T_world_box, float)) @ np.asarray(T_world_hand, float)
        return cls(tuple(box_dims_m), face, side, T_box_hand, success, source, repetition,
                   dict(meta or {}))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Demonstration:
        return cls(
            box_dims_m=tuple(d["box_dims_m"]), face=d["face"], side=d["side"],
            T_box_hand=tuple(tuple(r) for r in d["T_box_hand"]), success=bool(d["success"]),
            source=d["source"], repetition=int(d.get("repetition", 0)),
            meta=dict(d.get("meta", {})),
        )


def save_demonstrations(path: str | Path, demos: list[Demonstration]) -> None:
    """Write demonstrations as JSON (one list of records)."""
    Path(path).write_text(json.dumps([d.to_dict() for d in demos], indent=1))


def load_demonstrations(path: str | Path) -> list[Demonstration]:
    return [Demonstration.from_dict(d) for d in json.loads(Path(path).read_text())]


def synthetic_demonstrations(
    rng: np.random.Generator, repetitions: int = 3, *, noise_mm: float = 2.0,
    noise_rad: float = 0.03,
) -> list[Demonstration]:
    """A parametric operator following the protocol (source "synthetic_model"), for tests.

    The operator's grasp in the face frame: TCP depth into the box = min(25 mm, depth / 2),
    lateral offset 0, a tilt about the thumb axis growing with the jaw span (0.25 rad at 90 mm),
    a depth-dependent thumb offset, Gaussian noise; each pose is then expressed in the box frame
    with a random one of the face's symmetric images (180 deg about the normal).
    """
    demos = []
    for spec in protocol(repetitions):
        dims_m = np.asarray(spec.box_dims_mm, dtype=float) / 1000.0
        x = tree_input(dims_m, spec.face, spec.side)
        y = np.array([
            0.1 * (x[2] - 45.0), 0.0, min(25.0, x[2] / 2.0), 0.25 * x[1] / 90.0, 0.0, 0.0
        ])
        y[:3] += rng.normal(0.0, noise_mm, 3)
        y[3:] += rng.normal(0.0, noise_rad, 3)
        T_face_hand = pose_from_vector(y)
        if rng.random() < 0.5:
            G = np.eye(4)
            G[:3, :3] = Rotation.from_euler("z", np.pi).as_matrix()
            T_face_hand = G @ T_face_hand
        T_box_hand = face_frame(dims_m, spec.face, spec.side) @ T_face_hand
        demos.append(Demonstration(
            tuple(dims_m), spec.face, spec.side, T_box_hand, True, "synthetic_model",
            spec.repetition,
        ))
    return demos
