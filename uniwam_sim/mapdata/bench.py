"""MAP-Bench builder: held-out benchmark targets, SE(2) pose clusters, train / eval splits.

Report, "MAP-Bench": feasible initial poses are clustered in SE(2) with the normalized distance
(Eq. map-se2-distance)::

    d(x_i, x_j) = sqrt((||p_i - p_j|| / r_p)^2 + (wrap(theta_i - theta_j) / r_theta)^2)

Clusters are the connected components of the graph linking poses with ``d < 1`` (within one
scene: poses of different scenes are never near-duplicate views), so no pose of one split is
closer than 1 normalized unit to a pose of the other. Whole clusters go to one split (shuffled
with the seed, eval filled up to ``eval_fraction`` of the episodes). Each row carries ``target``,
``cluster``, ``pose``, ``map``, ``range`` (short < 1.5 m, mid, long >= 3.5 m) and one of the five
instructions chosen with a fixed seed. Benchmark targets (``bench_targets`` drawn with the seed,
all by default) are excluded from the rest of the data: ``rest.jsonl`` lists only episodes of
other targets.

Output: ``train.jsonl``, ``eval.jsonl``, ``rest.jsonl``, ``meta.json`` (``r_p``, ``r_theta``,
seed, counts, benchmark targets, the smallest cross-split distance).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .. import se2
from ..metrics import range_of

__all__ = ["BenchConfig", "build_bench", "cluster_poses", "se2_distance"]


@dataclass(frozen=True)
class BenchConfig:
    seed: int = 0
    r_p: float = 0.5  # metres
    r_theta: float = math.radians(30.0)  # radians
    eval_fraction: float = 0.3
    bench_targets: int | None = None

    def __post_init__(self):
        if not (self.r_p > 0 and self.r_theta > 0):
            raise ValueError(f"r_p and r_theta must be > 0; got r_p={self.r_p}, r_theta={self.r_theta}")
        if not 0.0 < self.eval_fraction < 1.0:
            raise ValueError(f"eval_fraction must be in (0, 1); got {self.eval_fraction}")
        if self.bench_targets is not None and self.bench_targets < 1:
            raise ValueError(f"bench_targets must be >= 1 or None; got {self.bench_targets}")


def se2_distance(a, b, r_p: float, r_theta: float) -> np.ndarray:
    """Pairwise normalized SE(2) distance (Eq. map-se2-distance) of poses a (N, 3) and b (M, 3)
    -> (N, M)."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    dp = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    dth = se2.wrap_angle(a[:, None, 2] - b[None, :, 2])
    return np.sqrt((dp / r_p) ** 2 + (dth / r_theta) ** 2)


def cluster_poses(poses, r_p: float, r_theta: float) -> np.ndarray:
    """Connected-component labels (N,) of the graph linking poses with distance < 1."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    n = len(poses)
    if n == 0:
        return np.zeros(0, int)
    rows, cols = [], []
    step = 2048
    for i in range(0, n, step):
        d = se2_distance(poses[i:i + step], poses, r_p, r_theta)
        r, c = np.nonzero(d < 1.0)
        rows.append(r + i)
        cols.append(c)
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    return labels


def _write_jsonl(path: Path, rows) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    os.replace(tmp, path)


def build_bench(data_dir, out_dir, cfg: BenchConfig = BenchConfig()) -> dict:
    """Build MAP-Bench from a mapdata directory's ``manifest.jsonl``; returns ``meta``."""
    data, out = Path(data_dir), Path(out_dir)
    mpath = data / "manifest.jsonl"
    if not mpath.is_file():
        raise ValueError(f"no manifest.jsonl in {data} (run `uniwam-sim mapdata --out {data}` first)")
    rows = [json.loads(line) for line in mpath.read_text().splitlines() if line.strip()]
    if not rows:
        raise ValueError(f"{mpath} lists no episodes")
    rows.sort(key=lambda r: r["id"])
    tkey = lambda r: f"{r['scene']}/{r['target']}"  # noqa: E731
    targets = sorted({tkey(r) for r in rows})
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xBE7C]))
    n_bench = len(targets) if cfg.bench_targets is None else min(cfg.bench_targets, len(targets))
    bench = set(np.asarray(targets)[rng.permutation(len(targets))[:n_bench]].tolist())
    bench_rows = [r for r in rows if tkey(r) in bench]
    rest = [r for r in rows if tkey(r) not in bench]

    # Clusters per scene.
    cluster_of: dict[str, str] = {}
    for scene in sorted({r["scene"] for r in bench_rows}):
        sr = [r for r in bench_rows if r["scene"] == scene]
        labels = cluster_poses([r["initial_pose"] for r in sr], cfg.r_p, cfg.r_theta)
        for r, lab in zip(sr, labels, strict=True):
            cluster_of[r["id"]] = f"{scene}/c{int(lab):04d}"
    clusters = sorted(set(cluster_of.values()))
    sizes = {c: 0 for c in clusters}
    for c in cluster_of.values():
        sizes[c] += 1
    order = [clusters[i] for i in rng.permutation(len(clusters))]
    want = cfg.eval_fraction * len(bench_rows)
    eval_clusters, n_eval = set(), 0
    for c in order:
        if n_eval >= want or len(eval_clusters) == len(clusters) - 1:
            break
        eval_clusters.add(c)
        n_eval += sizes[c]

    def bench_row(r):
        if "instruction_index" in r:  # the instruction the episode was recorded (and trains) with
            k = int(r["instruction_index"])
        else:  # rows from generators that did not record it: a seeded pick per episode id
            k = int(np.random.default_rng(np.random.SeedSequence([cfg.seed, zlib.crc32(r["id"].encode())]))
                    .integers(len(r["instructions"])))
        dist = float(np.hypot(r["initial_pose"][0] - r["map"][0], r["initial_pose"][1] - r["map"][1]))
        return {"id": r["id"], "episode": r["path"], "scene": r["scene"], "target": r["target"],
                "category": r["category"], "cluster": cluster_of[r["id"]], "pose": r["initial_pose"], "map": r["map"],
                "range": range_of(dist), "start_distance": dist, "instruction": r["instructions"][k],
                "instruction_index": k}

    train = [bench_row(r) for r in bench_rows if cluster_of[r["id"]] not in eval_clusters]
    evals = [bench_row(r) for r in bench_rows if cluster_of[r["id"]] in eval_clusters]
    # Smallest cross-split distance, per scene (the no-leakage guarantee: >= 1).
    min_cross = math.inf
    for scene in sorted({r["scene"] for r in bench_rows}):
        a = [r["pose"] for r in train if r["scene"] == scene]
        b = [r["pose"] for r in evals if r["scene"] == scene]
        if a and b:
            min_cross = min(min_cross, float(se2_distance(a, b, cfg.r_p, cfg.r_theta).min()))
    out.mkdir(parents=True, exist_ok=True)
    _write_jsonl(out / "train.jsonl", train)
    _write_jsonl(out / "eval.jsonl", evals)
    _write_jsonl(out / "rest.jsonl", [{"id": r["id"], "episode": r["path"], "scene": r["scene"], "target": r["target"]}
                                      for r in rest])

    def by_range(split):
        return {k: sum(1 for r in split if r["range"] == k) for k in ("short", "mid", "long")}

    meta = {
        **asdict(cfg), "distance": "sqrt((|dp|/r_p)^2 + (wrap(dtheta)/r_theta)^2) (report eq. map-se2-distance)",
        "link_threshold": 1.0, "cluster_scope": "scene",
        "source": {"data": str(data), "manifest_sha256": hashlib.sha256(mpath.read_bytes()).hexdigest()},
        "bench_targets": sorted(bench),
        "counts": {"train": len(train), "eval": len(evals), "rest": len(rest), "clusters": len(clusters),
                   "eval_clusters": len(eval_clusters), "bench_targets": len(bench),
                   "train_by_range": by_range(train), "eval_by_range": by_range(evals)},
        "min_cross_split_distance": None if math.isinf(min_cross) else min_cross,
    }
    tmp = out / "meta.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
    os.replace(tmp, out / "meta.json")
    return meta
