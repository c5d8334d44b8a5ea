"""The stream-ablation study of scripts/stream_ablations.sh: one `uniwam_policy.experiments`
Study, built the same way in every process so that all of them share one cache.

    python scripts/_stream_study.py train ARM      # train one arm (side by side with the others)
    python scripts/_stream_study.py eval ARM|ref   # score one arm (or the stand-still + expert rows)
    python scripts/_stream_study.py table          # assemble every row from the cache
    python scripts/_stream_study.py pack DEST      # each trained arm of ARMS as DEST/<arm>.tar.xz
                                                   # (bf16 weights, no optimizer: to score elsewhere;
                                                   # one over 15 MiB as <arm>.tar.xz.p0of2, .p1of2)
    python scripts/_stream_study.py cells DEST     # each arm's scored cells as DEST/<arm>/<task>/results.json
                                                   # (the layout scripts/_stream_score_packs.py reads)

Environment: WORK (data under $WORK/npz and $WORK/demos_npz/<task>, cache under $WORK/cache),
OUT (results), ARMS, STEPS, TRAIN_MIN, EPT (episodes per task), EVAL_WORKERS (per process),
DEVICE, POLICY_MODE (the trained arms' sampler when scored: eager, or cudagraph on a GPU), TOK (the
frozen tokenizer's checkpoint), TASKS (whose demos train every arm), EVAL_TASKS
(the tasks an `eval` scores; default TASKS). Narrow EVAL_TASKS, never TASKS, to score a subset:
TASKS picks the training data, so changing it names other training runs.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from uniwam_policy import experiments as ex
from uniwam_policy.experiments import Arm, Study

# arm name -> (row label, variants of uniwam_policy.variants applied left to right[, training seed])
ARMS = {
    "a_unified": ("(a) unified tokens", ["a_unified"]),
    "b_separate": ("(b) separate experts", ["b_separate"]),
    "c_concat": ("(c) seq. concat.", ["c_concat"]),
    "d_mixed_joint": ("(d) mixed-stream, joint", ["d_mixed_joint"]),
    "d_mixed_independent": ("(d) mixed-stream, indep. (UniWAM-Base)", ["d_mixed_independent"]),
    # the report's EEF-frame ablation, on UniWAM-Base: base-frame instead of camera-frame targets
    "eef_base": ("(d) indep., base-frame EEF targets", ["d_mixed_independent", "eef_base"]),
    # UniWAM-Base again with training seed 1 (same data, same evaluation starts): how far one
    # retraining moves a row, the yardstick for every difference in the table
    "base_seed1": ("(d) indep. (UniWAM-Base), training seed 1", ["d_mixed_independent"], 1),
}


def _arms(names: list[str]) -> list[Arm]:
    out = []
    for n in names:
        if n == "ref":
            out += [Arm.zero(), Arm.expert()]
        elif n in ARMS:
            label, variants, *seed = ARMS[n]
            out.append(Arm(label, variants, train_seed=seed[0] if seed else None))
        else:
            raise SystemExit(f"unknown arm {n!r}; valid: {', '.join(ARMS)}, ref")
    return out


def study(names: list[str]) -> Study:
    env = os.environ
    work = Path(env["WORK"])
    tasks = tuple(env.get("TASKS", " ".join(ex.MM_TASKS)).split())
    eval_tasks = tuple(env.get("EVAL_TASKS", " ".join(tasks)).split())
    demos = tuple(str(work / "demos_npz" / t) for t in tasks if (work / "demos_npz" / t).is_dir())
    return Study(
        "stream_ablations", arms=_arms(names), preset="small", data=demos,
        mapdata=(str(work / "npz"),) if (work / "npz").is_dir() else (),  # none with SKIP_MAPDATA=1
        steps=int(env.get("STEPS", "1500")), tasks=eval_tasks, episodes=int(env.get("EPT", "25")), seed=0,
        device=env.get("DEVICE", "cuda"), max_minutes=float(env.get("TRAIN_MIN", "6")),
        train_args=("--tokenizer-from", env.get("TOK", "checkpoints/uniwam-small-mapnav")),
        eval_workers=int(env.get("EVAL_WORKERS", "3")), eval_policy_mode=env.get("POLICY_MODE", "eager"),
        setting="one-session")


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("train", "eval", "table", "pack", "cells"):
        raise SystemExit(__doc__)
    cmd, env = argv[0], os.environ
    cache, out = Path(env["WORK"]) / "cache", Path(env["OUT"])
    if cmd in ("pack", "cells"):
        if len(argv) != 2:
            raise SystemExit(f"{cmd} needs DEST\n{__doc__}")
        names = env.get("ARMS", " ".join(ARMS)).split()
        return (_pack if cmd == "pack" else _cells)(names, out, Path(argv[1]))
    if cmd == "table":
        names = env.get("ARMS", " ".join(ARMS)).split() + ["ref"]
        res = ex.run_study(study(names), out / "stream_ablations", cache_dir=cache, on_error="record",
                           eval_only=True)  # never trains: every arm is scored at STEPS or not at all
        print(ex.results_table(res))
        return 0
    name = argv[1]
    ex.run_study(study([name]), out / "parts" / f"{cmd}_{name}", cache_dir=cache, on_error="record",
                 train_only=cmd == "train", eval_only=cmd == "eval")
    return 0


def _pack(names: list[str], out: Path, dest: Path) -> int:
    import json
    import tarfile
    import tempfile

    from uniwam_policy.checkpoint import export_checkpoint

    dest.mkdir(parents=True, exist_ok=True)
    for n in names:
        row = json.loads((out / "parts" / f"train_{n}" / "results.json").read_text())["rows"][0]
        run_dir = row["run_dir"]
        if run_dir is None:  # the arm's training failed: its row says why
            raise SystemExit(f"arm {n!r} has no trained checkpoint to pack: {row.get('note')}")
        with tempfile.TemporaryDirectory() as tmp:
            info = export_checkpoint(run_dir, os.path.join(tmp, n))
            with tarfile.open(dest / f"{n}.tar.xz.tmp", "w:xz") as tar:
                tar.add(os.path.join(tmp, n), arcname=Path(run_dir).name)
        os.replace(dest / f"{n}.tar.xz.tmp", dest / f"{n}.tar.xz")
        size = (dest / f"{n}.tar.xz").stat().st_size
        parts = split_file(dest / f"{n}.tar.xz")
        print(n, Path(run_dir).name, info, size, "bytes packed in", len(parts), "file(s)")
    return 0


# The device hands back files of at most 16 MiB; (b) has two action DiTs, 20 MB of bf16 weights.
PART_BYTES = 15 * 2**20


def _parts(path: Path) -> list[tuple[int, int, Path]]:
    """The existing ``path.p<i>of<n>`` files as (i, n, file), in index order."""
    found = [(int(m.group(1)), int(m.group(2)), p) for p in path.parent.glob(path.name + ".p*")
             if (m := re.fullmatch(re.escape(path.name) + r"\.p(\d+)of(\d+)", p.name))]
    return sorted(found)


def split_file(path: Path, part_bytes: int = PART_BYTES) -> list[Path]:
    """Leave ``path`` whole if it fits in ``part_bytes``, else replace it by ``path.p0of<n>``,
    ``path.p1of<n>``, ... of at most ``part_bytes`` each (joined again by :func:`join_parts`).
    Parts left by an earlier split of the same name are removed first."""
    for *_, old in _parts(path):
        old.unlink()
    if path.stat().st_size <= part_bytes:
        return [path]
    n = -(-path.stat().st_size // part_bytes)
    parts = []
    with open(path, "rb") as f:
        for i in range(n):
            part = path.with_name(f"{path.name}.p{i}of{n}")
            part.with_name(part.name + ".tmp").write_bytes(f.read(part_bytes))
            os.replace(part.with_name(part.name + ".tmp"), part)
            parts.append(part)
    path.unlink()
    return parts


def join_parts(path: Path, out: Path) -> Path:
    """``path`` itself if it exists, else its parts ``path.p<i>of<n>`` joined into ``out`` (the
    parts may lie in a read-only folder). Raises FileNotFoundError naming a missing part."""
    if path.is_file():
        return path
    parts = _parts(path)
    if not parts:
        raise FileNotFoundError(f"neither {path} nor its parts {path.name}.p0of<n>, ... exist")
    n = parts[0][1]
    have = {(i, k) for i, k, _ in parts}
    for i in range(n):
        if (i, n) not in have:
            raise FileNotFoundError(f"{path}.p{i}of{n} is missing "
                                    f"(have {', '.join(p.name for *_, p in parts)})")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as f:
        for _, k, p in parts:
            if k == n:
                f.write(p.read_bytes())
    os.replace(tmp, out)
    return out


def _cells(names: list[str], out: Path, dest: Path) -> int:
    import json
    import shutil

    n = 0
    for name in names:
        path = out / "parts" / f"eval_{name}" / "results.json"
        if not path.is_file():
            print(f"{name}: not scored here ({path} missing)")
            continue
        for task, cell in json.loads(path.read_text())["rows"][0].get("tasks", {}).items():
            src = Path(cell["dir"]) / "results.json"
            if src.is_file():
                (dest / name / task).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dest / name / task / "results.json")
                n += 1
    print(f"{n} cells copied under {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
