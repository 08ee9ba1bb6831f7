"""Tables 1-5 and Figs. 3 and 5 of paper 003 from a protocol campaign's records (core, no ROS).

Input is plain records (what ``report_cli`` reads from the bags): one ``RunRecord`` per run
with its probes and lift outcomes. Output: Markdown tables and PNG figures.

- Table 1: the run's best grasp per object and method, mean and standard deviation over runs:
  world X / Y of the palm (cm), the along-object coordinate (cm), the metric measured there.
- Table 2: stable / partial / failure totals (% of lifts), success rate (%), stability score
  (eq. 4) per object and method.
- Tables 3-5: stable / partial / fail counts of every experiment (run), one table per object.
- Fig. 3: every explored point (palm, world X / Y) per object and method, best points marked.
- Fig. 5: left, convergence of the current best's along-object coordinate over the
  observations (each run a line); right, the stability states of every experiment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .records import REPORTED_OUTCOMES, Outcome
from .stability import StabilitySummary, summarize

METHOD_LABELS = {"grid": "UNI", "bo": "BO", "ubo": "UBO"}
METHOD_COLORS = {"grid": "tab:green", "bo": "tab:blue", "ubo": "tab:orange"}


@dataclass
class ProbeRecord:
    probe: int
    x: np.ndarray  # (2,) probe coordinates (along, across), m
    world_xy: np.ndarray  # (2,) palm position, m
    q_v: float
    best_x: np.ndarray  # (2,) the run's best after this observation, m


@dataclass
class RunRecord:
    trial_id: int
    object: str
    method: str
    run: int
    best_x: np.ndarray  # (2,) m, object frame
    best_world: np.ndarray  # (2,) m
    best_observed: float
    lift_outcomes: list[int]
    probes: list[ProbeRecord] = field(default_factory=list)
    outcome: str = Outcome.COMPLETED


def _ordered(values: Sequence[str], preferred: Sequence[str]) -> list[str]:
    seen = list(dict.fromkeys(values))
    return [v for v in preferred if v in seen] + [v for v in seen if v not in preferred]


def _groups(runs: Sequence[RunRecord]) -> tuple[list[str], list[str]]:
    from .protocol import METHODS, OBJECTS

    return (_ordered([r.object for r in runs], OBJECTS),
            _ordered([r.method for r in runs], METHODS))


def completed(runs: Sequence[RunRecord]) -> list[RunRecord]:
    """The runs that finished their stability test (failed runs are listed separately)."""
    return [r for r in runs if r.outcome in REPORTED_OUTCOMES and r.lift_outcomes]


def _fmt(v: float, digits: int = 2) -> str:
    return "-" if not np.isfinite(v) else f"{v:.{digits}f}"


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _header(objects: list[str], methods: list[str], first: str = "") -> list[str]:
    cols = [f"{o} {METHOD_LABELS.get(m, m)}" for o in objects for m in methods]
    return [f"| {first} | " + " | ".join(cols) + " |",
            "|---|" + "---:|" * len(cols)]


def table1(runs: Sequence[RunRecord]) -> str:
    """Optimal positions (cm) and metric: mean and std over the runs of each object x method."""
    runs = completed(runs)
    objects, methods = _groups(runs)
    rows = [("mu X-cord (cm)", lambda r: 100 * r.best_world[0], True),
            ("sigma X-cord (cm)", lambda r: 100 * r.best_world[0], False),
            ("mu Y-cord (cm)", lambda r: 100 * r.best_world[1], True),
            ("sigma Y-cord (cm)", lambda r: 100 * r.best_world[1], False),
            ("mu along (cm)", lambda r: 100 * r.best_x[0], True),
            ("sigma along (cm)", lambda r: 100 * r.best_x[0], False),
            ("mu grasp metric (N^3)", lambda r: r.best_observed, True),
            ("sigma grasp metric (N^3)", lambda r: r.best_observed, False)]
    lines = _header(objects, methods)
    for label, value, is_mean in rows:
        cells = []
        for o in objects:
            for m in methods:
                mu, sd = _mean_std([value(r) for r in runs if r.object == o and r.method == m])
                cells.append(_fmt(mu if is_mean else sd))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table2(runs: Sequence[RunRecord]) -> str:
    """Stability states (% of lifts), success rate and stability score per object x method."""
    runs = completed(runs)
    objects, methods = _groups(runs)
    summaries = {(o, m): summarize([v for r in runs if r.object == o and r.method == m
                                    for v in r.lift_outcomes])
                 for o in objects for m in methods}

    def pct(n: int, s: StabilitySummary) -> float:
        return 100.0 * n / s.n_lifts if s.n_lifts else float("nan")

    rows = [("Total stable (%)", lambda s: pct(s.stable, s)),
            ("Total partial (%)", lambda s: pct(s.partial, s)),
            ("Total failure (%)", lambda s: pct(s.failure, s)),
            ("Success rate (%)", lambda s: s.success_rate if s.n_lifts else float("nan")),
            ("Stability score", lambda s: s.stability_score if s.n_lifts else float("nan")),
            ("Lifts", lambda s: float(s.n_lifts))]
    lines = _header(objects, methods)
    for label, value in rows:
        cells = [_fmt(value(summaries[(o, m)]), 0 if label == "Lifts" else 1)
                 for o in objects for m in methods]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def frequency_table(runs: Sequence[RunRecord], obj: str) -> str:
    """Tables 3-5: stable / partial / fail counts of each experiment of one object."""
    _, methods = _groups(runs)
    runs = [r for r in completed(runs) if r.object == obj]
    n_exp = max((r.run for r in runs), default=-1) + 1
    head = ["| | " + " | ".join(f"{METHOD_LABELS.get(m, m)} {c}" for m in methods
                                 for c in ("Stable", "Partial", "Fail")) + " |",
            "|---|" + "---:|" * (3 * len(methods))]
    for e in range(n_exp):
        cells = []
        for m in methods:
            rs = [r for r in runs if r.method == m and r.run == e]
            if not rs:
                cells += ["-"] * 3
                continue
            s = summarize(rs[0].lift_outcomes)
            cells += [str(s.stable), str(s.partial), str(s.failure)]
        head.append(f"| Exp {e + 1} | " + " | ".join(cells) + " |")
    return "\n".join(head) + "\n"


def figure3(runs: Sequence[RunRecord], path: Path) -> None:
    """Scatter of the explored points (palm X / Y, cm), best points marked, per object x method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects, methods = _groups(runs)
    fig, axes = plt.subplots(len(objects), len(methods), squeeze=False,
                             figsize=(3.6 * len(methods), 3.2 * len(objects)))
    for i, o in enumerate(objects):
        for j, m in enumerate(methods):
            ax = axes[i][j]
            rs = [r for r in runs if r.object == o and r.method == m]
            pts = np.array([p.world_xy for r in rs for p in r.probes]).reshape(-1, 2)
            ax.scatter(100 * pts[:, 1], 100 * pts[:, 0], s=6, alpha=0.5,
                       color=METHOD_COLORS.get(m, "gray"), label="explored")
            best = np.array([r.best_world for r in completed(rs)]).reshape(-1, 2)
            ax.scatter(100 * best[:, 1], 100 * best[:, 0], s=60, marker="*", color="k",
                       label="best of a run")
            ax.set_title(f"{o} {METHOD_LABELS.get(m, m)} ({len(pts)} probes)", fontsize=9)
            ax.set_xlabel("world Y (cm)")
            ax.set_ylabel("world X (cm)")
            ax.set_aspect("equal", adjustable="datalim")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure5(runs: Sequence[RunRecord], path: Path) -> None:
    """Left: the current best's along coordinate (cm) against the observation; right: stability
    states (stable, partial, failure) of each experiment, per object (rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects, methods = _groups(runs)
    fig, axes = plt.subplots(len(objects), 2, squeeze=False, figsize=(11, 3.2 * len(objects)))
    for i, o in enumerate(objects):
        ax = axes[i][0]
        for m in methods:
            for k, r in enumerate(r for r in runs if r.object == o and r.method == m):
                if not r.probes:
                    continue
                n = np.arange(1, len(r.probes) + 1)
                y = 100 * np.array([p.best_x[0] for p in r.probes])
                ax.plot(n, y, color=METHOD_COLORS.get(m, "gray"), alpha=0.7, lw=1,
                        label=METHOD_LABELS.get(m, m) if k == 0 else None)
        ax.set_title(f"{o}: convergence of the best grasp", fontsize=9)
        ax.set_xlabel("observation")
        ax.set_ylabel("best along-object position (cm)")
        ax.legend(fontsize=7)
        ax = axes[i][1]
        labels, st, pa, fa = [], [], [], []
        for m in methods:
            for r in sorted((r for r in completed(runs) if r.object == o and r.method == m),
                            key=lambda r: r.run):
                s = summarize(r.lift_outcomes)
                labels.append(f"{METHOD_LABELS.get(m, m)}{r.run + 1}")
                st.append(s.stable)
                pa.append(s.partial)
                fa.append(s.failure)
        xs = np.arange(len(labels))
        ax.bar(xs, st, color="tab:green", label="stable")
        ax.bar(xs, pa, bottom=st, color="tab:olive", label="partial")
        ax.bar(xs, fa, bottom=np.add(st, pa), color="tab:red", label="failure")
        ax.set_xticks(xs, labels, rotation=90, fontsize=7)
        ax.set_ylabel("lifts")
        ax.set_title(f"{o}: stability states per experiment", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(runs: Sequence[RunRecord], out_dir: Path | str, *, title: str = "",
                 notes: Sequence[str] = ()) -> Path:
    """Write report.md with Tables 1-5 and fig3.png / fig5.png into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects, _ = _groups(runs)
    done = {id(r) for r in completed(runs)}
    failed = [r for r in runs if id(r) not in done]
    figure3(runs, out / "fig3_explored_points.png")
    figure5(runs, out / "fig5_convergence_stability.png")
    n_probes = sum(len(r.probes) for r in runs)
    n_lifts = sum(len(r.lift_outcomes) for r in runs)
    parts = [f"# {title or 'Haptic exploration protocol'} (paper 003)\n",
             f"{len(runs)} runs ({len(runs) - len(failed)} completed), {n_probes} probes, "
             f"{n_lifts} lifts.\n", *[f"- {n}\n" for n in notes],
             "\n## Table 1: best grasp of each run (mean and std over runs)\n",
             table1(runs),
             "\n## Table 2: stability states, success rate and stability score (eq. 4)\n",
             table2(runs)]
    for k, o in enumerate(objects):
        parts += [f"\n## Table {3 + k}: stability per experiment, {o}\n",
                  frequency_table(runs, o)]
    if failed:
        parts.append("\n## Runs without a stability test\n")
        parts += [f"- trial {r.trial_id}: {r.object} {r.method} run {r.run}: {r.outcome}\n"
                  for r in failed]
    parts += ["\n## Fig. 3: explored points\n", "![](fig3_explored_points.png)\n",
              "\n## Fig. 5: convergence and stability\n",
              "![](fig5_convergence_stability.png)\n"]
    path = out / "report.md"
    path.write_text("".join(parts))
    return path

