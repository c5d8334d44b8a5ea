"""uniwam_policy.experiments: MAP-Data fractions, resume, skipped variants, tables."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from uniwam_policy import experiments as ex
from uniwam_policy.experiments import Arm, Study


def _mapdata_files(tmp_path, targets=8, per_target=3):
    d = tmp_path / "md"
    d.mkdir()
    for t in range(targets):
        for e in range(per_target):
            np.savez(d / f"s0-{t // 4:05d}-{t % 4:02d}-{e:03d}.npz", x=np.zeros(1))
    return d, sorted(str(p) for p in d.glob("*.npz"))


def test_fraction_subset_is_deterministic_nested_and_sized(tmp_path):
    _, files = _mapdata_files(tmp_path)
    assert len(ex.mapdata_groups(files)) == 8
    subsets = {}
    for f, n_targets in ((0.0, 0), (0.25, 2), (0.5, 4), (1.0, 8)):
        keep = ex.select_fraction(files, f, seed=0)
        assert len(keep) == 3 * n_targets  # whole targets: every episode of a kept target
        assert keep == ex.select_fraction(list(reversed(files)), f, seed=0)  # order-free
        assert keep == ex.select_fraction(files, f, seed=0)  # deterministic
        subsets[f] = set(keep)
    assert subsets[0.25] <= subsets[0.5] <= subsets[1.0]
    assert subsets[1.0] == set(files)
    others = [set(ex.select_fraction(files, 0.25, seed=s)) for s in range(1, 6)]
    assert any(o != subsets[0.25] for o in others)  # the seed picks the targets
    # Per-file grouping and names that are not MAP-Data ids.
    assert len(ex.select_fraction(files, 0.25, seed=0, group="file")) == 6
    assert ex.mapdata_groups(["/a/demo_1.npz", "/a/demo_2.npz"]) == {"demo_1": ["/a/demo_1.npz"], "demo_2": ["/a/demo_2.npz"]}
    assert len(ex.select_fraction(files[:3], 0.25)) == 3  # at least one target when f > 0
    with pytest.raises(ValueError):
        ex.select_fraction(files, 1.5)


def test_mapdata_subset_dir_holds_the_selection(tmp_path):
    d, files = _mapdata_files(tmp_path)
    a = ex.mapdata_subset([str(d)], 0.5, tmp_path / "subsets", seed=0)
    b = ex.mapdata_subset([str(d)], 0.5, tmp_path / "subsets", seed=0)
    assert a == b and a["files"] == 12 and a["groups"] == 4 and a["total_groups"] == 8
    linked = sorted(os.path.realpath(p) for p in (tmp_path / "subsets").glob("frac050-*/*.npz"))
    assert linked == sorted(os.path.realpath(f) for f in ex.select_fraction(files, 0.5, seed=0))
    assert ex.mapdata_subset([str(d)], 0.0, tmp_path / "subsets")["dir"] is None


def test_arm_and_study_validation():
    with pytest.raises(ValueError, match="mapdata_fraction"):
        Arm("x", mapdata_fraction=0.3)
    with pytest.raises(ValueError, match="reference"):
        Arm("z", ["no_causal_mask"], kind="zero")
    with pytest.raises(ValueError, match="unique"):
        Study("s", arms=(Arm("a"), Arm("a")))
    with pytest.raises(ValueError, match="mapdata"):
        Study("s", arms=(Arm("a", mapdata_fraction=0.5),))
    with pytest.raises(ValueError, match="eval_policy_mode 'cudagraph' needs a CUDA evaluation device; got 'cpu'"):
        Study("s", arms=(Arm("a"),), eval_policy_mode="cudagraph")
    assert Study("s", arms=(Arm("a"),), device="cpu", eval_device="cuda", eval_policy_mode="cudagraph")
    assert Study("s", arms=(Arm("a"),), eval_policy_mode="compilefull").eval_policy_mode == "compilefull"
    with pytest.raises(ValueError, match="train_seed"):
        Arm("s", train_seed=-1)
    with pytest.raises(ValueError, match="train seed"):
        Arm("z", kind="zero", train_seed=1)
    assert Arm("a", "no_causal_mask").variants == ("no_causal_mask",)
    assert Arm.zero().kind == "zero" and Arm.expert().kind == "expert"


def test_import_does_not_pull_the_simulator():
    code = ("import sys, uniwam_policy.experiments; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('mujoco', 'uniwam_sim')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ---------------------------------------------------------------- resume (fake evaluator)
def _fake_records(policy: str, n: int, task: str):
    mm = task.startswith("mm-")
    return [{"index": i, "range": ("short", "mid", "long")[i % 3], "pos_error_m": 0.1 * (i + 1),
             "head_error_rad": 0.01, "success": (i == 0) if mm else None, "stop_reason": "max_steps",
             "policy": policy} for i in range(n)]


@pytest.fixture
def fake_eval(monkeypatch):
    import uniwam_sim.evaluate as sim_eval

    calls = []

    def evaluate(cfg, out_dir=None, *, progress=True, initial_configs=None):
        calls.append((cfg.policy, cfg.task, cfg.episodes, cfg.seed))
        eps = _fake_records(cfg.policy, cfg.episodes, cfg.task)
        from uniwam_sim import metrics

        res = {"config": {"task": cfg.task, "policy": cfg.policy}, "summary": metrics.summarize(eps),
               "episodes": eps, "wall_s": 0.5}
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, "results.json"), "w") as f:
            json.dump(res, f)
        return res

    monkeypatch.setattr(sim_eval, "evaluate", evaluate)
    return calls


@pytest.fixture
def spy_train(monkeypatch):
    import uniwam_policy.train as train

    calls = []
    real = train.main

    def main(argv):
        calls.append(list(argv))
        return real(argv)

    monkeypatch.setattr(train, "main", main)
    return calls


@pytest.fixture(scope="module")
def episode_dir(tmp_path_factory):
    from uniwam_policy.data import save_episode, synthetic_episodes

    d = tmp_path_factory.mktemp("eps")
    for i, ep in enumerate(synthetic_episodes(4, 4, 40, seed=0, hw=(80, 96))):
        save_episode(str(d / f"ep{i}.npz"), ep)
    return str(d)


def test_resume_skips_a_finished_arm(tmp_path, episode_dir, fake_eval, spy_train):
    study = Study("t", arms=(Arm("base"), Arm("same config", ["learnable_4"]), Arm("missing", ["no_such_variant_zz"]),
                             Arm.zero()),
                  preset="tiny", data=(episode_dir,), steps=2, tokenizer_steps=1, batch_size=2,
                  tasks=("map-nav",), episodes=3, setting="tiny")
    first = ex.run_study(study, tmp_path / "out", progress=False, log=lambda m: None)
    # learnable_4 is the default token count: the same resolved config shares the base run.
    assert len(spy_train) == 1
    assert [c[0] for c in fake_eval] == [first["rows"][0]["run_dir"], "zero"]
    rows = {r["label"]: r for r in first["rows"]}
    assert rows["same config"]["run_dir"] == rows["base"]["run_dir"]
    assert rows["missing"]["status"] == "skipped" and "NAMES" in rows["missing"]["note"]
    assert rows["base"]["steps_done"] == 2 and rows["base"]["params"] > 1e6
    assert rows["base"]["summary"]["counts"]["total"] == 3

    again = ex.run_study(study, tmp_path / "out", progress=False, log=lambda m: None)
    assert len(spy_train) == 1 and len(fake_eval) == 2  # nothing retrained or re-evaluated
    strip = lambda rs: [{k: v for k, v in r.items() if k != "trained_now"} for r in rs]  # noqa: E731
    assert strip(again["rows"]) == strip(first["rows"])

    # A lost evaluation is redone from the kept checkpoint; more episodes are a new evaluation.
    ev = next(iter(first["rows"][0]["tasks"].values()))["dir"]
    os.remove(os.path.join(ev, "results.json"))
    ex.run_study(study, tmp_path / "out", progress=False, log=lambda m: None)
    assert len(spy_train) == 1 and len(fake_eval) == 3
    saved = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [r["label"] for r in saved["rows"]] == ["base", "same config", "missing", "stand still (zero)"]
    assert "| base |" in (tmp_path / "out" / "results.md").read_text()


def _results(setting="tiny"):
    def summ(pos, head, sr=None):
        s = {"E_pos_cm": {"short": pos, "mid": None, "long": 2 * pos, "overall": 1.5 * pos},
             "E_head_deg": {"short": head, "mid": None, "long": head, "overall": head},
             "counts": {"short": 1, "mid": 0, "long": 1, "total": 2}, "success": sr}
        return s

    def row(label, kind="train", variants=(), frac=None, sr=None, status="ok", note=None):
        s = summ(10.0, 3.0, sr) if status == "ok" else None
        return {"label": label, "kind": kind, "variants": list(variants), "mapdata_fraction": frac,
                "status": status, "note": note, "params": 1_220_000 if kind == "train" else None,
                "steps": 30 if kind == "train" else None, "steps_done": 30 if kind == "train" else None,
                "train_wall_s": 60.0 if kind == "train" else None, "eval_wall_s": 30.0, "mapdata": None,
                "tasks": {} if s is None else {"mm-pour": {"category": "mobile_manipulation", "summary": s, "episodes": 2,
                                                           "stop_reasons": {"max_steps": 2}}},
                "summary": s}

    from uniwam_sim.metrics import wilson_interval

    sr = {"rate": 0.5, "ci95": list(wilson_interval(1, 2)), "n": 2}
    return {"study": "demo", "setting": setting, "device": "CPU test", "eval_device": "CPU test", "wall_s": 90.0,
            "spec": {"preset": "tiny", "steps": 30, "seed": 0},
            "tasks": {"mm-pour": {"id": "mm-pour", "embodiment": "cobot_magic", "category": "mobile_manipulation"}},
            "rows": [row("(d) indep.", variants=["d_mixed_independent"], sr=sr),
                     row("(b) separate", variants=["b_separate"], status="skipped", note="variant b_separate not in NAMES"),
                     row("expert", kind="expert", sr=sr)]}


def test_table_contents():
    res = _results()
    md = ex.results_table(res)
    lines = md.splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    for col in ("E_pos Short", "E_pos Mid", "E_pos Long", "E_pos Overall", "E_head Short", "E_head Overall",
                "SR (95% CI)", "params", "steps", "train min", "eval min", "status"):
        assert col in head
    assert len(lines) == 2 + 3 and all(line.count("|") == lines[0].count("|") for line in lines)
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    row = dict(zip(head, cells, strict=True))
    assert row["E_pos Short"] == "10.00" and row["E_pos Mid"] == "–" and row["E_pos Overall"] == "15.00"
    lo, hi = (100 * v for v in res["rows"][0]["summary"]["success"]["ci95"])
    assert 9.4 < lo < 9.5 and 90.5 < hi < 90.6  # the Wilson 95% interval of 1/2
    assert row["SR (95% CI)"] == f"50.0% [{lo:.1f}, {hi:.1f}] (n=2)"
    assert row["params"] == "1.22 M" and row["steps"] == "30" and row["train min"] == "1.0"
    assert "skipped: variant b_separate not in NAMES" in lines[3]
    assert "| expert | reference |" in lines[4]
    assert f"| (d) indep. | mm-pour | 2 | 15.00 | 3.00 | {row['SR (95% CI)']} | max_steps: 2 |" in ex.tasks_table(res)
    note = ex.scale_note(res)
    assert "meaningless" in note and "preset `tiny`" in note and "(b) separate" in note
    assert "meaningless" not in ex.scale_note(_results("full"))


def test_plot_results_both_layouts():
    import matplotlib

    matplotlib.use("Agg")
    res = _results()
    fig = ex.plot_results(res)
    assert len(fig.axes) == 3 and ex.figure_png(fig)[:4] == b"\x89PNG"
    res["rows"][0]["mapdata_fraction"] = 0.5
    fig = ex.plot_results(res, x="fraction")
    assert fig.axes[0].get_xlabel().startswith("MAP-Data")


def test_an_unfinished_training_resumes_in_its_dir(tmp_path, episode_dir, fake_eval, monkeypatch):
    import uniwam_policy.train as train

    real, calls = train.main, []

    def stop_early(argv):  # the first call stops at step 1, as --max-minutes would
        calls.append(list(argv))
        if len(calls) == 1:
            argv = [("1" if prev == "--steps" else a) for prev, a in zip([None, *argv[:-1]], argv, strict=True)]
        return real(argv)

    monkeypatch.setattr(train, "main", stop_early)
    study = Study("t", arms=(Arm("base"),), preset="tiny", data=(episode_dir,), steps=2, tokenizer_steps=1,
                  batch_size=2, tasks=("map-nav",), episodes=1, setting="tiny")
    first = ex.run_study(study, tmp_path / "out", log=lambda m: None)["rows"][0]
    assert first["status"] == "partial" and first["steps_done"] == 1 and "1/2" in ex.results_table(
        ex.load_results(tmp_path / "out"))
    second = ex.run_study(study, tmp_path / "out", log=lambda m: None)["rows"][0]
    assert len(calls) == 2 and second["run_dir"] == first["run_dir"]
    assert second["status"] == "ok" and second["steps_done"] == 2
    assert len(fake_eval) == 2  # scored again at the new step


def test_an_arm_with_its_own_train_seed_trains_apart_and_is_scored_on_the_same_starts(
        tmp_path, episode_dir, fake_eval, spy_train):
    study = Study("t", arms=(Arm("base"), Arm("base, seed 1", train_seed=1)), preset="tiny",
                  data=(episode_dir,), steps=2, tokenizer_steps=1, batch_size=2, tasks=("map-nav",),
                  episodes=2, setting="tiny")
    res = ex.run_study(study, tmp_path / "out", progress=False, log=lambda m: None)
    seeds = [argv[argv.index("--seed") + 1] for argv in spy_train]
    assert seeds == ["0", "1"]
    base, seed1 = res["rows"]
    assert base["run_dir"] != seed1["run_dir"] and seed1["train_seed"] == 1 and base["train_seed"] is None
    # both rows scored from the study's seeded starts, so they pair episode by episode
    assert [(c[0], c[3]) for c in fake_eval] == [(base["run_dir"], 0), (seed1["run_dir"], 0)]


def test_eval_only_never_trains_and_scores_only_fully_trained_arms(tmp_path, episode_dir, fake_eval, monkeypatch):
    import uniwam_policy.train as train

    real, calls = train.main, []

    def one_step(argv):  # stops at step 1 of 2, as a capped training call would
        calls.append(list(argv))
        return real([("1" if prev == "--steps" else a) for prev, a in zip([None, *argv[:-1]], argv, strict=True)])

    monkeypatch.setattr(train, "main", one_step)
    study = Study("t", arms=(Arm("base"),), preset="tiny", data=(episode_dir,), steps=2, tokenizer_steps=1,
                  batch_size=2, tasks=("map-nav",), episodes=1, setting="tiny")
    ex.run_study(study, tmp_path / "out", log=lambda m: None, train_only=True)
    assert len(calls) == 1
    row = ex.run_study(study, tmp_path / "out", log=lambda m: None, eval_only=True)["rows"][0]
    assert len(calls) == 1 and not fake_eval  # neither trained on nor scored at 1/2 steps
    assert row["status"] == "partial" and row["steps_done"] == 1 and "eval_only" in row["note"]
    monkeypatch.setattr(train, "main", real)
    ex.run_study(study, tmp_path / "out", log=lambda m: None, train_only=True)
    row = ex.run_study(study, tmp_path / "out", log=lambda m: None, eval_only=True)["rows"][0]
    assert row["status"] == "ok" and row["steps_done"] == 2 and len(fake_eval) == 1
    with pytest.raises(ValueError, match="exclude"):
        ex.run_study(study, tmp_path / "out", train_only=True, eval_only=True)


# ------------------------------------------------------------- source weights and mixture
def _task_dirs(tmp_path, n=2):
    out = []
    for k in range(n):
        d = tmp_path / f"task{k}"
        d.mkdir()
        np.savez(d / "demo_0.npz", x=np.zeros(k + 1))
        out.append(str(d))
    return out


def _weights(specs):
    from uniwam_policy.train import _split_weight

    return [_split_weight(s) for s in specs]


def test_a_3_7_mixture_weighs_the_task_dirs_3_and_mapdata_7_at_every_fraction(tmp_path):
    a, b = _task_dirs(tmp_path)
    md, _ = _mapdata_files(tmp_path)
    arms = [Arm(f"{f}", mapdata_fraction=f) for f in (0.0, 0.25, 1.0)] + [Arm("whole")]
    study = Study("s", arms=tuple(arms), data=(a, b), mapdata=(str(md),), mixture=(3, 7))
    for arm in arms[1:]:
        specs, frac = ex._arm_data(study, arm, tmp_path / "cache")
        sub = str(md) if arm.mapdata_fraction is None else frac["dir"]
        assert specs == [f"{a}:1.5", f"{b}:1.5", f"{sub}:7.0"]
        assert _weights(specs) == [(a, 1.5), (b, 1.5), (sub, 7.0)]
    # f = 0: nothing to mix, the task data alone with its own weights (the same run as no mixture)
    specs, frac = ex._arm_data(study, arms[0], tmp_path / "cache")
    assert specs == [a, b] and frac["dir"] is None
    plain = Study("s", arms=(arms[0],), data=(a, b), mapdata=(str(md),))
    assert ex._train_key(study, arms[0], specs)[0] == ex._train_key(plain, arms[0], ex._arm_data(plain, arms[0], tmp_path)[0])[0]
    # without a mixture every source weighs 1: 1:1:1 per source
    assert ex._arm_data(plain, arms[2], tmp_path / "cache")[0] == [a, b, ex._arm_data(study, arms[2], tmp_path / "cache")[1]["dir"]]
    # entries' own weights split their group's share in proportion (task 1:2 -> 1 and 2 of 3)
    lop = Study("s", arms=(arms[3],), data=(f"{a}:1", f"{b}:2"), mapdata=(f"{md}:5",), mixture=(3, 7))
    assert _weights(ex._arm_data(lop, arms[3], tmp_path)[0]) == [(a, 1.0), (b, 2.0), (str(md), 7.0)]


def test_train_gets_the_weighted_data_args(tmp_path, monkeypatch):
    import uniwam_policy.train as train

    a, b = _task_dirs(tmp_path)
    md, _ = _mapdata_files(tmp_path)
    study = Study("s", arms=(Arm("half", mapdata_fraction=0.5),), data=(a, b), mapdata=(str(md),), mixture=(3, 7))
    calls = []
    monkeypatch.setattr(train, "main", lambda argv: calls.append(list(argv)) or 0)
    specs, frac = ex._arm_data(study, study.arms[0], tmp_path / "cache")
    ex._train(study, study.arms[0], specs, tmp_path / "run", False, lambda m: None)
    (argv,) = calls
    data = [argv[i + 1] for i, x in enumerate(argv) if x == "--data"]
    assert _weights(data) == [(a, 1.5), (b, 1.5), (frac["dir"], 7.0)]


def test_a_dir_weight_entry_round_trips_and_keys_the_training_run(tmp_path):
    (a,) = _task_dirs(tmp_path, 1)
    arm = Arm("base")

    def key_of(*data):
        study = Study("s", arms=(arm,), data=data)
        specs, _ = ex._arm_data(study, arm, tmp_path)
        return specs, ex._train_key(study, arm, specs)

    specs, (k05, spec) = key_of(f"{a}:0.5")
    assert specs == [f"{a}:0.5"] and _weights(specs) == [(a, 0.5)]
    assert spec["data"] == [{"files": [["demo_0.npz", os.path.getsize(os.path.join(a, "demo_0.npz"))]], "weight": 0.5}]
    assert ex._npz_files([f"{a}:0.5"]) == ex._npz_files([a])
    k2, k_bare, k1 = key_of(f"{a}:2")[1][0], key_of(a)[1][0], key_of(f"{a}:1")[1][0]
    assert len({k05, k2, k_bare}) == 3  # another weight is another run
    assert k1 == k_bare  # weight 1 is the bare dir: runs cached before weights keep their keys
    assert key_of(a)[1][1]["data"] == [[["demo_0.npz", os.path.getsize(os.path.join(a, "demo_0.npz"))]]]
    with pytest.raises(ValueError, match="joint sampling"):  # its sampler would ignore the weights
        ex._train_key(Study("s", arms=(arm,), data=(f"{a}:2",)), Arm("u", ("a_unified",)), [f"{a}:2"])


def test_bad_mixture_or_weight_raises():
    arm = (Arm("a"),)
    for bad in ((3,), (3, 7, 1), (0, 7), (-1, 7), (3, float("nan")), (float("inf"), 7), ("x", 7), 3):
        with pytest.raises(ValueError, match="mixture") as e:
            Study("s", arms=arm, mixture=bad)
        assert repr(bad) in str(e.value)
    assert Study("s", arms=arm, mixture=[3, 7]).mixture == (3.0, 7.0)
    with pytest.raises(ValueError, match="weight"):
        Study("s", arms=arm, data=("/no/such/dir:-1",))
    with pytest.raises(ValueError, match="weights must be equal"):
        Study("s", arms=(Arm("h", mapdata_fraction=0.5),), mapdata=("/m1:1", "/m2:2"))


def test_a_mixture_study_trains_on_the_weighted_sources(tmp_path, episode_dir, fake_eval, spy_train):
    from uniwam_policy.data import save_episode, synthetic_episodes

    md = tmp_path / "md"
    md.mkdir()
    for i, ep in enumerate(synthetic_episodes(2, 0, 40, seed=1, hw=(80, 96))):
        save_episode(str(md / f"s0-00000-{i:02d}-000.npz"), ep)
    study = Study("t", arms=(Arm("100%", mapdata_fraction=1.0),), preset="tiny", data=(episode_dir,),
                  mapdata=(str(md),), mixture=(3, 7), steps=2, tokenizer_steps=1, batch_size=2,
                  tasks=("map-nav",), episodes=1, setting="tiny")
    (row,) = ex.run_study(study, tmp_path / "out", log=lambda m: None)["rows"]
    assert row["status"] == "ok" and row["steps_done"] == 2
    (argv,) = spy_train
    data = [argv[i + 1] for i, x in enumerate(argv) if x == "--data"]
    assert _weights(data) == [(episode_dir, 3.0), (row["mapdata"]["dir"], 7.0)] and data == row["data"]
