"""`expert_demos_from_bags`: demonstration_recorder bags -> the demonstrations file of the tree.

Each finished bag of a campaign holds one demonstration: `/demo/events` (ExpertDemoEvent:
START with the box, GRASP at the grasp instant, STOP with the outcome), `/demo/hand_pose` and
`/demo/box_pose` (PoseStamped, one world frame).  The demonstration is T_box_hand at the GRASP
mark: the last hand and box poses logged at or before it (the first after it when none came
before).  Records are labelled source "human_mocap"; demonstrations without GRASP or STOP are
skipped with a note.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from box_grasping.demonstrations import Demonstration, save_demonstrations
from regrasp_cell.bagio import campaign_index, read_bag
from regrasp_cell.bagio.boundary import inside
from regrasp_cell.bagio.errors import BagBoundaryError, BagReadError

__all__ = ["demonstrations_from_campaign", "main"]

GRASP, STOP = 1, 2


def _matrix(pose: object) -> np.ndarray:
    p, o = pose.position, pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def _at(messages: list, t_ns: int) -> object | None:
    before = [m for m in messages if m.log_time_ns <= t_ns]
    if before:
        return before[-1].msg
    return messages[0].msg if messages else None


def demonstrations_from_campaign(folder: Path | str) -> tuple[list[Demonstration], list[str]]:
    """(demonstrations in demo-id order, notes on the skipped ones) of one campaign folder."""
    folder = Path(folder)
    index, notes = campaign_index(folder)
    demos = []
    for demo_id in sorted(index):
        shard, entry = index[demo_id]
        try:
            bag = inside(shard, entry.bag, f"demonstration {demo_id}: bag")
            messages = read_bag(bag)
        except (BagReadError, BagBoundaryError) as error:
            notes.append(f"demonstration {demo_id}: unreadable ({error})")
            continue
        by_topic: dict[str, list] = {}
        for m in messages:
            by_topic.setdefault(m.topic, []).append(m)
        events = by_topic.get("/demo/events", [])
        grasp = next((e for e in events if e.msg.kind == GRASP), None)
        stop = next((e for e in events if e.msg.kind == STOP), None)
        if grasp is None or stop is None:
            notes.append(f"{bag.name}: no GRASP or STOP mark; skipped")
            continue
        hand = _at(by_topic.get("/demo/hand_pose", []), grasp.log_time_ns)
        box = _at(by_topic.get("/demo/box_pose", []), grasp.log_time_ns)
        if hand is None or box is None:
            notes.append(f"{bag.name}: no hand or box pose; skipped")
            continue
        if hand.header.frame_id != box.header.frame_id:
            notes.append(f"{bag.name}: hand in {hand.header.frame_id!r}, box in "
                         f"{box.header.frame_id!r}; skipped")
            continue
        e = stop.msg
        try:
            demos.append(Demonstration.from_world_poses(
                _matrix(box.pose), _matrix(hand.pose), tuple(e.box_dims_m), e.face, e.side,
                success=bool(e.success), source="human_mocap", repetition=int(e.repetition),
                meta={"bag": bag.name, "note": e.note},
            ))
        except ValueError as error:
            notes.append(f"{bag.name}: {error}; skipped")
    return demos, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="expert_demos_from_bags", description=__doc__.splitlines()[0])
    ap.add_argument("campaign", type=Path, help="campaign folder of demonstration_recorder")
    ap.add_argument("--out", type=Path, required=True, help="demonstrations JSON to write")
    args = ap.parse_args(argv)
    demos, notes = demonstrations_from_campaign(args.campaign)
    for note in notes:
        print(f"note: {note}")
    save_demonstrations(args.out, demos)
    ok = sum(d.success for d in demos)
    print(f"{len(demos)} demonstrations ({ok} successful) written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
