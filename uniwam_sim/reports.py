"""``uniwam-sim report RUN_DIR [RUN_DIR ...]``: merge evaluation runs into the report's layout.

Reads each run's ``results.json`` and writes, under ``--out``:
- ``report.md``: E_pos (cm) / E_head (deg) by range and success rates with 95% Wilson intervals,
  one row per run; then Overall E_pos / E_head with 95% bootstrap intervals (resampled within
  each range) and, for runs from the same starts as the first run, the paired difference to it
  with its interval (the first run is the reference);
- ``report.json``: the same numbers;
- ``trajectories_grid.png``: one panel per shared initial configuration (up to 24), every run's
  path overlaid, like the report's 24-scene figure (start ○, MAP ★, terminal heading arrows).
Runs are matched on their recorded initial configurations, so methods evaluated from the same
starts line up panel by panel.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

__all__ = ["intervals", "load_run", "merge_runs", "register"]

_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def run_colors(n: int) -> list:
    """``n`` distinct line colours, one per run: the eight above, or tab20's twenty beyond that
    (a cycle would draw two runs of one grid in one colour)."""
    if n <= len(_COLORS):
        return list(_COLORS[:n])
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    order = [*range(0, 20, 2), *range(1, 20, 2)]  # the ten dark shades first, then the light ones
    return [cmap(order[i % 20]) for i in range(n)]


def load_run(run_dir: str | os.PathLike) -> dict:
    path = Path(run_dir) / "results.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir!s} has no results.json (is it an `uniwam-sim eval --out` directory?)")
    res = json.loads(path.read_text())
    res["_name"] = res.get("config", {}).get("policy") or Path(run_dir).name
    return res


def _key(ep: dict) -> str:
    return json.dumps(ep["initial_config"], sort_keys=True)


def merge_runs(runs: list[dict]) -> dict:
    """{"rows": [(name, summary)], "shared": [initial-config keys present in every run]}."""
    names = [r["_name"] for r in runs]
    seen: dict[str, int] = {}
    for i, n in enumerate(names):  # two runs of the same policy get distinct labels
        if names.count(n) > 1:
            seen[n] = seen.get(n, 0) + 1
            names[i] = f"{n} ({seen[n]})"
    keys = [set(_key(e) for e in r["episodes"]) for r in runs]
    shared = sorted(set.intersection(*keys)) if keys else []
    return {"rows": list(zip(names, [r["summary"] for r in runs], strict=True)), "shared": shared}


def _plot_grid(runs: list[dict], names: list[str], shared: list[str], path: Path, max_panels: int = 24) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import embodiments
    from .viz import plot_episode

    keys = shared[:max_panels]
    if not keys:
        return
    radius = embodiments.load(runs[0]["config"]["embodiment"]).base.radius
    cols = min(6, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.7 * cols, 2.9 * rows), squeeze=False)
    by_key = [{_key(e): e for e in r["episodes"]} for r in runs]
    colors = run_colors(len(runs))
    for ax, k in zip(axes.ravel(), keys, strict=False):
        for j, (lookup, name) in enumerate(zip(by_key, names, strict=True)):
            ep = lookup[k]
            if j == 0:
                plot_episode(ax, ep, radius, label=name, color=colors[j])
                ax.set_title(f"{ep['category'].replace('_', ' ')}, {ep['start_distance_m']:.1f} m", fontsize=8)
            else:
                import numpy as np

                traj = np.asarray(ep["trajectory"])
                c = colors[j]
                ax.plot(traj[:, 0], traj[:, 1], color=c, lw=1.4, label=name)
                end = traj[-1]
                ax.annotate("", xy=(end[0] + 0.3 * math.cos(end[2]), end[1] + 0.3 * math.sin(end[2])), xytext=end[:2],
                            arrowprops={"arrowstyle": "-|>", "color": c, "lw": 1.4})
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def intervals(runs: list[dict], names: list[str], n_boot: int = 4000) -> list[dict]:
    """Per run: Overall E_pos / E_head with 95% bootstrap intervals and, where the run shares
    the first run's starts (same episode indices and seeds), the paired difference to it."""
    from .metrics import overall_bootstrap

    ref = runs[0]["episodes"]
    rows = []
    for name, run in zip(names, runs, strict=True):
        eps = run["episodes"]
        if not any(e.get("range") for e in eps):
            continue  # fixed-base runs have no position errors
        paired = [(e.get("index"), e.get("seed")) for e in eps] == [
            (e.get("index"), e.get("seed")) for e in ref]
        row = {"name": name, "paired_with": names[0] if paired else None}
        for metric in ("E_pos", "E_head"):
            row[metric] = overall_bootstrap(eps, ref if paired else None, metric=metric,
                                            n_boot=n_boot)
        rows.append(row)
    return rows


def intervals_table(rows: list[dict]) -> str:
    def ci(v, lo_hi, nd=1):
        return f"{v:.{nd}f} [{lo_hi[0]:.{nd}f}, {lo_hi[1]:.{nd}f}]"

    ref = next((r["paired_with"] for r in rows if r["paired_with"]), None)
    lines = [f"| Run | Overall E_pos (cm) [95% CI] | vs {ref or 'reference'} | Overall E_head (deg) "
             f"[95% CI] | vs {ref or 'reference'} |", "|---|---|---|---|---|"]
    for r in rows:
        cells = []
        for m in ("E_pos", "E_head"):
            b = r[m]
            cells += [ci(b["overall"], b["ci"]),
                      ci(b["diff"], b["diff_ci"]) if "diff" in b else "–"]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(run_dirs: list[str], out: str | os.PathLike, names: list[str] | None = None) -> dict:
    from .evaluate import results_table

    runs = [load_run(d) for d in run_dirs]
    if names is not None:
        if len(names) != len(runs):
            raise ValueError(f"got {len(names)} names for {len(runs)} runs: {names}")
        for r, n in zip(runs, names, strict=True):
            r["_name"] = n
    merged = merge_runs(runs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = [n for n, _ in merged["rows"]]
    cfg = runs[0]["config"]
    md = [
        f"# Report: {cfg['task']} on {cfg['embodiment']}",
        "",
        "Position error in cm, heading error in degrees, by initial distance to the MAP (short < 1.5 m, "
        "mid 1.5-3.5 m, long >= 3.5 m); Overall is the mean of the ranges present. SR with 95% Wilson interval.",
        "",
        results_table(merged["rows"]),
        "",
        "| Run | episodes | directory |",
        "|---|---|---|",
        *[f"| {n} | {r['summary']['counts']['total']} | `{d}` |" for n, r, d in zip(names, runs, run_dirs, strict=True)],
        "",
    ]
    ivals = intervals(runs, names)
    if ivals:
        md += [
            "Overall errors with 95% bootstrap intervals (4,000 draws, episodes resampled within "
            "each range). The difference columns are paired: both runs' errors at the same "
            f"resampled starts, so a start's shared difficulty cancels; reference `{names[0]}`, "
            "negative = lower error than it.",
            "",
            intervals_table(ivals),
            "",
        ]
    md += [
        f"{len(merged['shared'])} initial configurations are shared by all runs"
        + (" (trajectory grid: `trajectories_grid.png`)." if merged["shared"] else "."),
        "",
    ]
    (out / "report.md").write_text("\n".join(md))
    (out / "report.json").write_text(json.dumps({"rows": [{"name": n, "summary": s} for n, s in merged["rows"]],
                                                 "intervals": ivals,
                                                 "runs": list(map(str, run_dirs)), "shared": len(merged["shared"])},
                                                indent=1))
    _plot_grid(runs, names, merged["shared"], out / "trajectories_grid.png")
    return merged


def _main(args) -> int:
    from .evaluate import results_table

    names = [n.strip() for n in args.names.split(",")] if args.names else None
    merged = report(args.runs, args.out, names)
    print(results_table(merged["rows"]))
    print(f"\nwrote {args.out}/report.md, report.json" + (", trajectories_grid.png" if merged["shared"] else ""))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("report", help="merge evaluation runs into the report's tables and figures")
    p.add_argument("runs", nargs="+", help="`uniwam-sim eval --out` directories")
    p.add_argument("--out", default="runs/report")
    p.add_argument("--names", default=None, help="comma-separated row labels, one per run "
                   "(default: each run's policy)")
    p.set_defaults(fn=_main)
