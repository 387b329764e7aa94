"""The sweep's report: a markdown table of stored trials and plots of G per scenario family."""

from __future__ import annotations

import statistics
from collections import defaultdict
from pathlib import Path

from planner.experiments.sweep.spec import _FAMILY, POLICY_NAMES
from planner.experiments.sweep.store import _db_path, _sweep_row, read_results


def _g(value: float | None) -> str:
    return "-" if value is None else f"{value:.6g}"


def _hyperparameters_text(row: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in row["hyperparameters"].items()) or "-"


def _policies_of(rows: list[dict]) -> list[str]:
    seen = {p for row in rows for p in row["sum_aoi"]}
    return [p for p in POLICY_NAMES if p in seen]


def markdown_table(header: list[str], rows: list[list]) -> list[str]:
    """The lines of a markdown table; each cell is str()-ed, its | escaped."""

    def line(cells: list) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    return [line(header), "|" + "---|" * len(header), *map(line, rows)]


def report(out_dir) -> str:
    """The stored trials as a markdown table; writes out_dir/report-FAMILY.png, G per policy
    against the scenario, one plot per scenario family (paper-4-tau10..: G against tau)."""
    out = Path(out_dir)
    sweep = _sweep_row(out)
    rows = read_results(out)
    policies = _policies_of(rows)
    done = sum(row["status"] == "done" for row in rows)
    lines = [
        f"# Sweep {sweep['name']}",
        "",
        f"spec {sweep['spec_hash'][:16]}: {len(rows)} of {sweep['trials']} trials stored, "
        f"{done} done, {len(rows) - done} failed ({_db_path(out)})",
        "",
    ]
    header = (
        ["trial", "scenario", "seed", "preset", "hyperparameters"]
        + [f"G {p}" for p in policies]
        + ["bound", "env steps", "seconds", "attempts", "status"]
    )
    cells = []
    for row in rows:
        bound = (
            "-"
            if row["bound"] is None
            else (
                f"{row['bound']:.6g} ({row['bound_method']}"
                f"{', optimal' if row['bound_optimal'] and row['bound_method'] != 'exact' else ''})"
            )
        )
        status = row["status"] if row["error"] is None else f"{row['status']}: {row['error']}"
        cells.append(
            [row["key"], row["scenario"], row["seed"], row["preset"] or "-", _hyperparameters_text(row)]
            + [_g(row["sum_aoi"].get(p)) for p in policies]
            + [
                bound,
                "-" if row["env_steps"] is None else row["env_steps"],
                "-" if row["seconds"] is None else f"{row['seconds']:.1f}",
                row["attempts"],
                status,
            ]
        )
    lines += markdown_table(header, cells)
    plots = _plot(out, [row for row in rows if row["status"] == "done"], policies)
    if plots:
        lines += ["", "Plots: " + ", ".join(str(p) for p in plots)]
    return "\n".join(lines) + "\n"


def _family(name: str) -> tuple[str, str | None, int | None]:
    """(family, axis, value): paper-4-tau10 is (paper-4, tau, 10); a name without a trailing
    number is in the family "scenarios", without an axis."""
    match = _FAMILY.fullmatch(name)
    if match is None:
        return "scenarios", None, None
    return match["family"], match["axis"], int(match["value"])


def _plot(out: Path, rows: list[dict], policies: list[str]) -> list[Path]:
    from matplotlib.figure import Figure

    families: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        families[_family(row["scenario"])[0]].append(row)
    paths = []
    for family, members in families.items():
        axis = _family(members[0]["scenario"])[1]
        names = list(dict.fromkeys(row["scenario"] for row in members))

        def x_of(row: dict) -> float:
            return _family(row["scenario"])[2] if axis is not None else names.index(row["scenario"])

        series: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        for row in members:
            for policy in policies:
                value = row["sum_aoi"].get(policy)
                if value is None:
                    continue
                label = policy
                if policy == "dqn":
                    label = " ".join(["dqn", row["preset"], _hyperparameters_text(row)]).removesuffix(" -")
                series[label][x_of(row)].append(value)
            if row["bound"] is not None:
                series["bound"][x_of(row)] = [row["bound"]]
        figure = Figure(figsize=(7.0, 4.5), layout="constrained")
        ax = figure.add_subplot()
        for label, points in series.items():
            xs = sorted(points)
            means = [statistics.fmean(points[x]) for x in xs]
            style = {"linestyle": "--", "color": "black"} if label == "bound" else {}
            ax.plot(xs, means, marker="o", label=label, **style)
            if any(len(points[x]) > 1 for x in xs):  # the spread over seeds
                ax.fill_between(xs, [min(points[x]) for x in xs], [max(points[x]) for x in xs], alpha=0.2)
        if axis is None:
            ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
        ax.set_xlabel(axis or "scenario")
        ax.set_ylabel("sum-AoI G (mean over seeds)")
        ax.set_title(f"{family}: G per policy" + (f" against {axis}" if axis else ""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
        path = out / f"report-{family}.png"
        figure.savefig(path, dpi=110)
        paths.append(path)
    return paths
