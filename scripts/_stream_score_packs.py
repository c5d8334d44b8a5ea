"""Score the stream study's packed arms (``scripts/_stream_study.py pack``) off the GPU machine,
and assemble the study's table from per-(arm, task) evaluation directories.

    python scripts/_stream_score_packs.py eval PACKS ROOT [TASKS]   # resumable; ROOT/<arm>/<task>/
    python scripts/_stream_score_packs.py table ROOT OUT            # OUT/results.{json,md}

``eval`` unpacks each ``PACKS/<arm>.tar.xz`` (bf16 weights; or its parts ``<arm>.tar.xz.p0of<n>``,
``.p1of<n>``, ... where the pack was split to come back from the device) under ``ROOT/ckpt/<arm>``, then
scores the stand-still and scripted-expert rows and every arm on each task (comma list; default
the four ``mm-*`` tasks), EPT episodes per task (default 25), seed 0, EVAL_WORKERS processes
(default 2), on DEVICE (default cpu). A cell already holding ``results.json`` -- scored here or
copied from the GPU machine's cache -- is kept, and an interrupted cell resumes per episode.

``table`` pools each row's episodes over the tasks it has, gives E_pos / E_head with 95 %
bootstrap intervals over base starts (the tasks share them: ``per_start``) and the paired
difference to UniWAM-Base (same starts: episode index and seed; on the tasks both rows have,
saying so where that is not all of them), the success rate with its Wilson interval (over
episodes), and one line per (row, task) naming the device that scored it.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tarfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _stream_study import ARMS, join_parts  # noqa: E402  (arm name -> label, variants)
from uniwam_policy.experiments import MM_TASKS, task_info  # noqa: E402

BASE = "d_mixed_independent"
REFS = {"zero": "stand still (zero)", "expert": "scripted expert"}


def _unpack(packs: Path, root: Path) -> list[str]:
    names = []
    whole = {p.name[: -len(".tar.xz")] for p in packs.glob("*.tar.xz")}
    split = {p.name.split(".tar.xz.p")[0] for p in packs.glob("*.tar.xz.p0of*")}  # split_file's parts
    for name in sorted(whole | split):
        if name not in ARMS:
            raise SystemExit(f"unknown arm pack {name!r}.tar.xz; valid: {', '.join(ARMS)}")
        dst = root / "ckpt" / name
        if not (dst / "train_state.json").is_file():
            tar_path = join_parts(packs / f"{name}.tar.xz", root / "ckpt" / f"{name}.tar.xz")
            tmp = dst.with_name(name + ".unpacking")
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            with tarfile.open(tar_path) as tar:
                for m in tar.getmembers():
                    if m.isfile():  # flatten the run-dir folder of the pack
                        m.name = Path(m.name).name
                        tar.extract(m, tmp, filter="data")
            shutil.rmtree(dst, ignore_errors=True)  # a folder without train_state.json is no checkpoint
            os.replace(tmp, dst)  # whole or not at all
            if tar_path.parent != packs:  # joined from parts here: the unpacked folder replaces it
                tar_path.unlink()
        names.append(name)
    return names


def score(packs: Path, root: Path, tasks: list[str]) -> None:
    from uniwam_sim.evaluate import EvalConfig, evaluate

    arms = [a for a in ARMS if a in _unpack(packs, root)]
    n, workers = int(os.environ.get("EPT", "25")), int(os.environ.get("EVAL_WORKERS", "2"))
    device = os.environ.get("DEVICE", "cpu")
    # references first (cheap), then task by task so every arm has the same tasks at any time
    jobs = [(r, t) for r in REFS for t in tasks] + [(a, t) for t in tasks for a in arms]
    for name, task in jobs:
        out = root / name / task
        if (out / "results.json").is_file():
            continue
        policy = name if name in REFS else str(root / "ckpt" / name)
        t0 = time.time()
        res = evaluate(EvalConfig(task=task, embodiment=task_info(task)["embodiment"], policy=policy,
                                  episodes=n, seed=0, workers=workers, device=device, video_episodes=()),
                       out, progress=False)
        s = res["summary"]
        print(f"{name} {task}: {time.time() - t0:.0f} s, E_pos {s['E_pos_cm']['overall']:.1f} cm, "
              f"SR {s['success']['rate'] if s['success'] else None}", flush=True)


def _ci(b: dict, key: str = "ci") -> str:
    lo, hi = b[key]
    return f"[{lo:.1f}, {hi:.1f}]"


def per_start(episodes: list[dict]) -> list[dict]:
    """One record per base start, in first-seen order. The ``mm-*`` tasks draw their episodes
    from the same seeds, so episode i starts from the same base pose and docking target in every
    task and a start's episodes on two tasks are not independent draws of the docking error
    (UniWAM-Base: 176 and 174 cm on two tasks). The intervals therefore resample starts, each
    with its errors averaged over its tasks (|heading|, as E_head takes it). Raises ValueError
    if one (index, seed) has two start poses or ranges."""
    groups: dict[tuple, list[dict]] = {}
    for e in episodes:
        groups.setdefault((e["index"], e["seed"]), []).append(e)
    out = []
    for (index, seed), g in groups.items():
        starts = {json.dumps((e.get("initial_config") or {}).get("start_pose")) for e in g}
        if len(starts) != 1 or len({e["range"] for e in g}) != 1:
            raise ValueError(f"episode {index} (seed {seed}) starts differently across tasks: "
                             f"{sorted(starts)}, ranges {sorted({str(e['range']) for e in g})}")
        scored = [e for e in g if e.get("pos_error_m") is not None]
        out.append({"index": index, "seed": seed, "range": g[0]["range"], "tasks": len(g),
                    "pos_error_m": (sum(e["pos_error_m"] for e in scored) / len(scored)) if scored else None,
                    "head_error_rad": (sum(abs(e["head_error_rad"]) for e in scored) / len(scored)) if scored else None})
    return out


def table(root: Path, out: Path) -> dict:
    from uniwam_sim import metrics
    from uniwam_sim.fileio import write_text_atomic

    names = [n for n in (*ARMS, *REFS) if (root / n).is_dir()]
    cells, rows = [], []
    for name in names:
        eps, tasks = [], [t for t in MM_TASKS if (root / name / t / "results.json").is_file()]
        if not tasks:  # its first cell is still being scored
            continue
        for task in tasks:
            res = json.loads((root / name / task / "results.json").read_text())
            eps += [e | {"task": task} for e in res["episodes"]]  # tasks in MM_TASKS order in every row
            cells.append({"row": name, "task": task, "device": res["config"]["device"],
                          "policy": res["config"]["policy"], "episodes": len(res["episodes"]),
                          "summary": res["summary"], "wall_s": res.get("wall_s")})
        rows.append({"row": name, "label": ARMS[name][0] if name in ARMS else REFS[name],
                     "variants": ARMS[name][1] if name in ARMS else [], "tasks": tasks, "episodes": eps})
    base = next((r for r in rows if r["row"] == BASE), None)
    for r in rows:
        r["summary"] = metrics.summarize(r["episodes"])
        starts = per_start(r["episodes"])
        r["starts"] = len(starts)
        for m in ("E_pos", "E_head"):  # starts resampled, not episodes (per_start)
            r[m] = metrics.overall_bootstrap(starts, metric=m)
        # paired with Base on the tasks both have (the device time can run out before a row has
        # every task): each side's episodes of those tasks, from the same starts
        common = [t for t in r["tasks"] if base is not None and t in base["tasks"]]
        if r is base or not common:
            continue
        r["paired_tasks"] = common
        mine = per_start([e for e in r["episodes"] if e["task"] in common])
        ref = per_start([e for e in base["episodes"] if e["task"] in common])
        for m in ("E_pos", "E_head"):
            d = metrics.overall_bootstrap(mine, ref, metric=m)
            r[m] |= {"diff": d["diff"], "diff_ci": d["diff_ci"]}
    md = ["| Row | variants | tasks (episodes; starts) | Overall E_pos (cm) [95% CI] | vs Base | Overall E_head (deg) "
          "[95% CI] | vs Base | SR (95% Wilson) |", "|" + "---|" * 8]
    for r in rows:
        sr = r["summary"]["success"]
        sr_cell = "–" if not sr else f"{100 * sr['rate']:.1f}% [{100 * sr['ci95'][0]:.1f}, {100 * sr['ci95'][1]:.1f}]"
        n = len(r.get("paired_tasks", ()))
        on = (f" (on {n} task{'s' * (n != 1)})" if n and (n < len(r["tasks"]) or n < len(base["tasks"])) else "")
        diff = {m: (f"{r[m]['diff']:+.1f} {_ci(r[m], 'diff_ci')}{on}" if "diff" in r[m] else "–")
                for m in ("E_pos", "E_head")}
        md.append(f"| {r['label']} | {', '.join(r['variants']) or 'reference'} | {len(r['tasks'])} "
                  f"({len(r['episodes'])}; {r['starts']}) | {r['E_pos']['overall']:.1f} {_ci(r['E_pos'])} | {diff['E_pos']} | "
                  f"{r['E_head']['overall']:.1f} {_ci(r['E_head'])} | {diff['E_head']} | {sr_cell} |")
    md += ["", "| Row | task | device | episodes | E_pos Overall (cm) | E_head Overall (deg) | SR |", "|" + "---|" * 7]
    for c in cells:
        s = c["summary"]
        sr = "–" if not s["success"] else f"{100 * s['success']['rate']:.0f}%"
        md.append(f"| {c['row']} | {c['task']} | {c['device']} | {c['episodes']} | {s['E_pos_cm']['overall']:.1f} | "
                  f"{s['E_head_deg']['overall']:.1f} | {sr} |")
    out.mkdir(parents=True, exist_ok=True)
    result = {"base": BASE, "rows": [{k: v for k, v in r.items() if k != "episodes"} for r in rows],
              "cells": cells, "created": time.strftime("%Y-%m-%d %H:%M:%S")}
    write_text_atomic(out / "results.json", json.dumps(result, indent=1))
    write_text_atomic(out / "results.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return result


def main(argv: list[str]) -> int:
    if len(argv) >= 3 and argv[0] == "eval":
        tasks = argv[3].split(",") if len(argv) > 3 else list(MM_TASKS)
        score(Path(argv[1]), Path(argv[2]), tasks)
        return 0
    if len(argv) == 3 and argv[0] == "table":
        table(Path(argv[1]), Path(argv[2]))
        return 0
    raise SystemExit(__doc__)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
