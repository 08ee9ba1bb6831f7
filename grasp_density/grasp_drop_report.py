"""The grasp-and-drop report (paper 001, Figs. 12-16) from a campaign's bags.

    grasp_drop_report CAMPAIGN [--bag-root bags] [--model-folder bags/models/grasp_density]
                      [--out DIR]

Reads the GraspDropTrial records of the campaign (`/grasp_drop/trials`; unreadable bags are
reported and skipped), counts s, e_r, e_p per object and mode (Fig. 15, with r_rp of eq. 17
and r_r of eq. 18), draws the Fig. 16 bar charts and, from the densities the server saved for
the campaign, the projections of Figs. 13-14: m(i, j) = integral of d([i, j, z], theta) dz for
fixed gripper orientations theta in the object frame. Writes report.md, summary.json and the
PNGs to DIR (default <bag-root>/<campaign>/report/).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from grasp_density import grasp_drop as gd
from grasp_density.data import TrialRow, read_trials
from grasp_density.projection import integrated_along_axis
from grasp_density.se3_density import SE3Density
from regrasp_cell.bagio import campaign_folder
from regrasp_cell.perception.symmetry import SymmetryGroup, rotation_angle_rad

MODE_LABELS = {"initial": "initial densities", "demo": "demonstration-based initial",
               "empirical": "empirical densities", "best": "best achievable grasp"}
DISPLAY_GAMMA = 0.3
OBJECT_SYMMETRY = {"basket": SymmetryGroup.cyclic(2, "z")}
"""Rotations that leave a catalog object unchanged (`regrasp_cell.sim.objects`): the basket's
half turn about its z axis. An estimate off by one of them aligns the grasps as well as the
true pose does, so the pose audit also reports the error modulo these."""
VIEWS = {  # fixed gripper orientations of the projections: approach direction, closing axis
    "top, close along x": ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
    "top, close along y": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "side (+x), close along y": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
}


def fig15(rows: list[TrialRow]) -> dict[str, dict[str, gd.Counts]]:
    """object -> mode -> Counts, modes in protocol order."""
    table: dict[str, dict[str, gd.Counts]] = {}
    for row in rows:
        modes = table.setdefault(row.object, {})
        modes[row.mode] = modes.get(row.mode, gd.Counts()).add(row.outcome)
    return {o: {m: table[o][m] for m in gd.MODES if m in table[o]} for o in table}


def pose_errors(rows: list[TrialRow]) -> dict[str, tuple[float, float, float, int]]:
    """object -> (median position error mm, median angle error deg, median angle error deg
    modulo the object's symmetry `OBJECT_SYMMETRY`, n) of the estimates."""
    out = {}
    for name in sorted({r.object for r in rows}):
        pairs = [(r.T_world_perceived, r.T_world_true) for r in rows if r.object == name
                 and r.T_world_perceived is not None and r.T_world_true is not None]
        if not pairs:
            continue
        group = OBJECT_SYMMETRY.get(name, SymmetryGroup.none())
        dp = [1000 * np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in pairs]
        da = [np.degrees(rotation_angle_rad(a[:3, :3], b[:3, :3])) for a, b in pairs]
        ds = [np.degrees(rotation_angle_rad(a[:3, :3], b[:3, :3], group)) for a, b in pairs]
        out[name] = (float(np.median(dp)), float(np.median(da)), float(np.median(ds)),
                     len(pairs))
    return out


def _fmt(v: float) -> str:
    return "n/a" if math.isnan(v) else f"{v:.3f}"


def markdown_table(table: dict[str, dict[str, gd.Counts]]) -> str:
    """Fig. 15 as Markdown (plus the uncounted trials)."""
    lines = ["| object | density | s | e_r | e_p | r_rp | r_r | not counted |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for name, modes in table.items():
        for mode, c in modes.items():
            lines.append(f"| {name} | {MODE_LABELS[mode]} | {c.s} | {c.e_r} | {c.e_p} | "
                         f"{_fmt(c.r_rp)} | {_fmt(c.r_r)} | {c.uncounted} |")
    return "\n".join(lines) + "\n"


def bar_chart(table: dict[str, dict[str, gd.Counts]], path: Path) -> None:
    """Fig. 16: r_rp (a) and r_r (b) per object, one bar per density."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(table)
    modes = [m for m in gd.MODES if any(m in table[o] for o in names)]
    colours = {"initial": "tab:red", "demo": "tab:orange", "empirical": "tab:green",
               "best": "tab:blue"}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    width = 0.8 / max(1, len(modes))
    for ax, rate, title in ((axes[0], "r_rp", "(a) r_rp, eq. 17"),
                            (axes[1], "r_r", "(b) r_r, eq. 18")):
        for k, mode in enumerate(modes):
            values = [getattr(table[o][mode], rate) if mode in table[o] else math.nan
                      for o in names]
            x = np.arange(len(names)) + (k - (len(modes) - 1) / 2) * width
            ax.bar(x, np.nan_to_num(values), width, label=MODE_LABELS[mode], color=colours[mode])
            for xi, o in zip(x, names, strict=True):  # s over the rate's denominator
                if mode in table[o]:
                    c = table[o][mode]
                    ax.annotate(f"{c.s}/{c.counted if rate == 'r_rp' else c.s + c.e_r}",
                                (xi, np.nan_to_num(getattr(c, rate)) + 0.01), ha="center",
                                fontsize=7)
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_title(title)
        ax.set_ylim(0, 1)
    axes[0].set_ylabel("success rate")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def projections(densities: dict[str, SE3Density], path: Path, *, half_extent_mm: float = 200.0,
                cells: int = 120) -> None:
    """Figs. 13-14: per density (rows) and fixed orientation (columns: three canonical ones,
    then the orientation of each later density's heaviest particle), m(i, j) over x, y of the
    object frame, integrated over z (closed form in `integrated_along_axis`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import PowerNorm

    from grasp_density import quaternion as quat

    grid = np.linspace(-half_extent_mm, half_extent_mm, cells)
    views = {view: quat.grasp_from_axes(np.array(a), np.array(c)) for view, (a, c) in
             VIEWS.items()}
    for label, density in list(densities.items())[1:]:  # and where the learned ones peak
        views[f"heaviest grasp of {label}"] = density.quaternions_[np.argmax(density.weights_)]
    maps = {(label, view): integrated_along_axis(density, grid, grid, q, axis=2)
            for label, density in densities.items() for view, q in views.items()}
    fig, axes = plt.subplots(len(densities), len(views), squeeze=False,
                             figsize=(3.2 * len(views), 3.0 * len(densities)))
    for c, view in enumerate(views):
        # one scale per column: an orientation a density does not support stays pale; a 5 deg
        # rotation kernel makes m very peaked, so a power scale shows its support
        top = max(float(maps[(label, view)].max()) for label in densities) or 1.0
        for r, label in enumerate(densities):
            ax = axes[r, c]
            ax.imshow(maps[(label, view)].T, origin="lower", cmap="Greens",
                      norm=PowerNorm(DISPLAY_GAMMA, vmin=0.0, vmax=top),
                      extent=(grid[0], grid[-1], grid[0], grid[-1]))
            ax.set_title(f"{label}\n{view}", fontsize=8)
            ax.set_xlabel("x (mm)", fontsize=7)
            ax.set_ylabel("y (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(campaign: str, rows: list[TrialRow], skipped: list[str], model_folder: Path,
                 out: Path) -> dict:
    """report.md, summary.json, fig16_rates.png and one projections PNG per object."""
    out.mkdir(parents=True, exist_ok=True)
    table = fig15(rows)
    errors = pose_errors(rows)
    wall = sum(r.wall_duration_s for r in rows)
    lines = [f"# Grasp-and-drop campaign `{campaign}` (paper 001, Fig. 15)", "",
             f"{len(rows)} trials recorded, {wall:.0f} s of runner wall time "
             f"({len(rows) / wall if wall else 0.0:.3f} trials/s); "
             f"{len(skipped)} bags skipped.", "", markdown_table(table),
             "r_rp = s / (s + e_r + e_p) (eq. 17), r_r = s / (s + e_r) (eq. 18); not counted: "
             "pose failures, grasps without an IK solution, respawns, failures of the cell.",
             "", "![success rates](fig16_rates.png)", "",
             "## Pose estimates against ground truth", "",
             "| object | median position error (mm) | median angle error (deg) "
             "| modulo symmetry (deg) | estimates |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {o} | {e[0]:.1f} | {e[1]:.1f} | {e[2]:.1f} | {e[3]} |"
              for o, e in errors.items()]
    lines += ["", "## Where the time goes", "",
              "| outcome | trials | median wall s | total wall s |", "|---|---:|---:|---:|"]
    for outcome in gd.OUTCOMES:
        walls = [r.wall_duration_s for r in rows if r.outcome == outcome]
        if walls:
            lines.append(f"| {outcome} | {len(walls)} | {np.median(walls):.2f} | "
                         f"{sum(walls):.0f} |")
    if table:
        bar_chart(table, out / "fig16_rates.png")
    for name in table:
        densities = {}
        for mode in ("initial", "demo", "empirical"):
            path = model_folder / f"{campaign}_{name}_{mode}.npz"
            if path.is_file():
                densities[MODE_LABELS[mode]] = SE3Density.load(path)
        if densities:
            png = f"projections_{name}.png"
            projections(densities, out / png)
            lines += ["", f"## Projections of the {name}'s densities (Figs. 13-14)", "",
                      "Green: m(i, j) = integral of d([i, j, z], theta) dz in the object frame "
                      "for the fixed gripper orientation of each column (colour scale m^0.3, "
                      "shared by a column).",
                      "",
                      f"![{name}]({png})"]
    if skipped:
        lines += ["", "## Skipped", ""] + [f"- {s}" for s in skipped]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    summary = {"campaign": campaign, "trials": len(rows), "wall_s": wall,
               "table": {o: {m: {"s": c.s, "e_r": c.e_r, "e_p": c.e_p, "uncounted": c.uncounted,
                                 "r_rp": c.r_rp, "r_r": c.r_r} for m, c in ms.items()}
                         for o, ms in table.items()},
               "pose_errors": errors, "skipped": skipped}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="grasp_drop_report", description=__doc__.splitlines()[0])
    parser.add_argument("campaign", help="campaign folder name under the bag root")
    parser.add_argument("--bag-root", type=Path, default=Path("bags"))
    parser.add_argument("--model-folder", type=Path, default=Path("bags/models/grasp_density"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        folder = campaign_folder(args.bag_root, args.campaign)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not folder.is_dir():
        print(f"error: no campaign folder {folder}", file=sys.stderr)
        return 2
    rows, skipped = read_trials(folder)
    out = args.out or folder / "report"
    write_report(args.campaign, rows, skipped, args.model_folder, out)
    print((out / "report.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
