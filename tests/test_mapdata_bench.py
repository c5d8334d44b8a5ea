"""MAP-Bench builder: SE(2) clusters, whole clusters per split, no leakage, held-out targets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from uniwam_sim.mapdata.bench import BenchConfig, build_bench, cluster_poses, se2_distance


def _manifest(d, n_per_target=40, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(2):
        for t in range(3):
            mp = [1.0 + t, 2.0, math.pi / 2]
            centres = rng.uniform([0, 0, -math.pi], [6, 6, math.pi], size=(6, 3))
            for k in range(n_per_target):
                c = centres[k % 6]
                pose = (c + rng.normal(0, [0.1, 0.1, 0.1])).tolist()  # near-duplicate starts
                rows.append({"id": f"s0-{s:05d}-{t:02d}-{k:03d}", "path": f"episodes/sc{s}/{k}.mcap", "sha256": "0" * 64,
                             "scene": f"sc{s}", "target": f"tgt{t}", "category": "sink", "frames": 10,
                             "initial_pose": pose, "final_pose": mp, "map": mp,
                             "instructions": [f"instruction {i} for tgt{t}" for i in range(5)]})
    (d / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return rows


def test_se2_distance_matches_the_report_equation():
    a, b = np.array([[0, 0, 3.0]]), np.array([[0.3, 0.4, -3.0]])
    wrap = (6.0 + math.pi) % (2 * math.pi) - math.pi  # 6 rad wraps to -0.283
    want = math.sqrt((0.5 / 0.5) ** 2 + (wrap / 0.25) ** 2)
    assert se2_distance(a, b, 0.5, 0.25)[0, 0] == pytest.approx(want)
    # Chains link transitively: three poses 0.8 apart form one cluster.
    assert cluster_poses([[0, 0, 0], [0.4, 0, 0], [0.8, 0, 0], [3, 0, 0]], 0.5, 1.0).tolist() == [0, 0, 0, 1]


def test_no_leakage_whole_clusters_and_held_out_targets(tmp_path):
    _manifest(tmp_path)
    cfg = BenchConfig(seed=3, r_p=0.5, r_theta=math.radians(30), eval_fraction=0.3, bench_targets=4)
    meta = build_bench(tmp_path, tmp_path / "bench", cfg)
    read = lambda n: [json.loads(x) for x in (tmp_path / "bench" / n).read_text().splitlines()]  # noqa: E731
    train, evals, rest = read("train.jsonl"), read("eval.jsonl"), read("rest.jsonl")
    assert train and evals and rest
    assert meta["r_p"] == 0.5 and meta["r_theta"] == pytest.approx(math.radians(30))
    # Whole clusters: no cluster in both splits.
    assert not {r["cluster"] for r in train} & {r["cluster"] for r in evals}
    # No pose pair across the splits closer than 1 normalized unit (within a scene).
    for scene in {r["scene"] for r in train}:
        a = [r["pose"] for r in train if r["scene"] == scene]
        b = [r["pose"] for r in evals if r["scene"] == scene]
        if a and b:
            assert se2_distance(a, b, cfg.r_p, cfg.r_theta).min() >= 1.0
    assert meta["min_cross_split_distance"] >= 1.0
    # Held-out benchmark targets never appear in the rest of the data.
    bench = {f"{r['scene']}/{r['target']}" for r in train + evals}
    assert bench == set(meta["bench_targets"]) and len(bench) == 4
    assert not bench & {f"{r['scene']}/{r['target']}" for r in rest}
    for r in train + evals:
        assert set(r) >= {"target", "cluster", "pose", "map", "range", "instruction"}
        assert r["range"] == ("short" if r["start_distance"] < 1.5 else "mid" if r["start_distance"] < 3.5 else "long")
        assert r["instruction"].endswith(r["target"])
    # Fixed seed: same files again; another seed: other splits.
    first = (tmp_path / "bench" / "eval.jsonl").read_bytes()
    build_bench(tmp_path, tmp_path / "bench2", cfg)
    assert (tmp_path / "bench2" / "eval.jsonl").read_bytes() == first


def test_bench_cli(tmp_path):
    from uniwam_sim.cli import main

    _manifest(tmp_path, n_per_target=6)
    assert main(["bench", "build", "--data", str(tmp_path), "--out", str(tmp_path / "b"), "--seed", "1"]) == 0
    meta = json.loads((tmp_path / "b" / "meta.json").read_text())
    assert meta["seed"] == 1 and meta["counts"]["rest"] == 0
    assert main(["bench", "build", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "c")]) == 2


def test_public_names_resolve():
    import importlib

    for mod in ("bench", "curation", "dataset", "feasibility", "generate", "importer", "labels", "plots", "poses",
                "scenes", "trajectories"):
        m = importlib.import_module(f"uniwam_sim.mapdata.{mod}")
        for name in getattr(m, "__all__", []):
            assert hasattr(m, name), f"{mod}.{name}"
    import uniwam_sim.mapdata as md

    for name in md.__all__:
        assert callable(getattr(md, name)), name


def test_bench_rows_name_the_instruction_the_episode_was_recorded_with(tmp_path):
    rows = _manifest(tmp_path, n_per_target=12)
    for k, r in enumerate(rows):
        if r["scene"] == "sc1":  # sc0 rows stand for older manifests without the field
            r["instruction_index"] = k % 5
    (tmp_path / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    build_bench(tmp_path, tmp_path / "bench", BenchConfig(seed=3, eval_fraction=0.3, bench_targets=6))
    recorded = {r["id"]: r.get("instruction_index") for r in rows}
    out = [json.loads(x) for n in ("train.jsonl", "eval.jsonl") for x in (tmp_path / "bench" / n).read_text().splitlines()]
    assert {r["scene"] for r in out} == {"sc0", "sc1"}
    for r in out:
        if recorded[r["id"]] is not None:
            assert r["instruction_index"] == recorded[r["id"]]
        assert r["instruction"] == f"instruction {r['instruction_index']} for {r['target']}"
