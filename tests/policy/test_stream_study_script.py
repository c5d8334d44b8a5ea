"""scripts/_stream_study.py builds one Study in every process: EVAL_TASKS narrows what an `eval`
scores without changing the training data, so a subset is scored from the same trained runs."""

import numpy as np
import pytest
from _scripts import load_repo_script
from uniwam_policy import experiments as ex


@pytest.fixture
def script():
    return load_repo_script("scripts/_stream_study.py")


def _train_keys(study):
    return [ex._train_key(study, arm, list(study.data))[0] for arm in study.arms]


def test_eval_tasks_narrow_scoring_not_training_data(script, tmp_path, monkeypatch):
    for t in ex.MM_TASKS:
        (tmp_path / "demos_npz" / t).mkdir(parents=True)
    monkeypatch.setenv("WORK", str(tmp_path))
    monkeypatch.delenv("TASKS", raising=False)
    monkeypatch.delenv("EVAL_TASKS", raising=False)
    full = script.study(["eef_base", "base_seed1"])
    assert full.tasks == tuple(ex.MM_TASKS) and len(full.data) == len(ex.MM_TASKS)

    monkeypatch.setenv("EVAL_TASKS", "mm-storage-box")
    sub = script.study(["eef_base", "base_seed1"])
    assert sub.tasks == ("mm-storage-box",)
    assert sub.data == full.data
    assert _train_keys(sub) == _train_keys(full)

    # narrowing TASKS instead changes the data, hence the runs: the trap EVAL_TASKS avoids
    monkeypatch.delenv("EVAL_TASKS")
    monkeypatch.setenv("TASKS", "mm-storage-box")
    narrowed = script.study(["eef_base", "base_seed1"])
    assert _train_keys(narrowed) != _train_keys(full)


def test_seed_arm_trains_apart_from_base(script, tmp_path, monkeypatch):
    (tmp_path / "demos_npz" / "mm-pour").mkdir(parents=True)
    monkeypatch.setenv("WORK", str(tmp_path))
    monkeypatch.setenv("TASKS", "mm-pour")
    s = script.study(["d_mixed_independent", "base_seed1"])
    assert [a.train_seed for a in s.arms] == [None, 1]
    base_key, seed1_key = _train_keys(s)
    assert base_key != seed1_key
    with pytest.raises(SystemExit, match="unknown arm"):
        script.study(["no_such_arm"])


def test_pack_split_and_join_round_trip(script, tmp_path):
    data = bytes(range(256)) * 41  # 10,496 bytes
    whole = tmp_path / "b_separate.tar.xz"
    whole.write_bytes(data)
    parts = script.split_file(whole, part_bytes=4096)
    assert [p.name for p in parts] == [f"b_separate.tar.xz.p{i}of3" for i in range(3)]
    assert not whole.exists() and all(p.stat().st_size <= 4096 for p in parts)
    joined = script.join_parts(whole, tmp_path / "out" / "b_separate.tar.xz")
    assert joined.read_bytes() == data and joined.parent.name == "out"

    small = tmp_path / "a_unified.tar.xz"
    small.write_bytes(b"x" * 100)
    assert script.split_file(small, part_bytes=4096) == [small] and small.is_file()
    assert script.join_parts(small, tmp_path / "unused") == small

    # a leftover temp file is no part; a later, smaller split removes the stale third part
    (tmp_path / "b_separate.tar.xz.p0of2.tmp").write_bytes(b"junk")
    whole.write_bytes(data[:6000])
    assert len(script.split_file(whole, part_bytes=4096)) == 2
    assert not list(tmp_path.glob("b_separate.tar.xz.p*of3"))
    assert script.join_parts(whole, tmp_path / "out2.tar.xz").read_bytes() == data[:6000]

    (tmp_path / "b_separate.tar.xz.p1of2").unlink()  # the last part: a count in the names catches it
    with pytest.raises(FileNotFoundError, match=r"b_separate\.tar\.xz\.p1of2 is missing"):
        script.join_parts(whole, tmp_path / "again.tar.xz")
    with pytest.raises(FileNotFoundError, match="neither"):
        script.join_parts(tmp_path / "c_concat.tar.xz", tmp_path / "x")


def test_score_packs_unpacks_a_split_pack(tmp_path):
    import tarfile

    packs_mod = load_repo_script("scripts/_stream_score_packs.py")
    run = tmp_path / "src" / "small-abc"
    run.mkdir(parents=True)
    (run / "train_state.json").write_text('{"step": 3}')
    (run / "model.safetensors").write_bytes(np.random.default_rng(0).bytes(16384))  # xz cannot shrink it
    packs = tmp_path / "packs"
    packs.mkdir()
    with tarfile.open(packs / "b_separate.tar.xz", "w:xz") as tar:
        tar.add(run, arcname=run.name)
    study = load_repo_script("scripts/_stream_study.py")
    assert len(study.split_file(packs / "b_separate.tar.xz", part_bytes=1024)) > 1
    packs.chmod(0o555)  # the device's files come back read-only
    try:
        names = packs_mod._unpack(packs, tmp_path / "root")
    finally:
        packs.chmod(0o755)
    ckpt = tmp_path / "root" / "ckpt" / "b_separate"
    assert names == ["b_separate"]
    assert (ckpt / "model.safetensors").read_bytes() == (run / "model.safetensors").read_bytes()
    assert (ckpt / "train_state.json").read_text() == '{"step": 3}'
    assert sorted(q.name for q in ckpt.parent.iterdir()) == ["b_separate"]  # no joined tarball left


def _cell(root, row, task, pos_m, device="cpu"):
    """A results.json as evaluate writes it, with the keys the table reads."""
    import json

    from uniwam_sim import metrics

    eps = [{"index": i, "seed": 100 + i, "range": ("short", "mid", "long")[i % 3], "pos_error_m": p,
            "head_error_rad": 0.1, "success": False} for i, p in enumerate(pos_m)]
    (root / row / task).mkdir(parents=True)
    (root / row / task / "results.json").write_text(json.dumps(
        {"config": {"device": device, "policy": row}, "summary": metrics.summarize(eps), "episodes": eps}))


def test_table_pairs_a_short_row_with_base_on_its_tasks(tmp_path):
    packs_mod = load_repo_script("scripts/_stream_score_packs.py")
    t1, t2 = ex.MM_TASKS[:2]
    root = tmp_path / "root"
    _cell(root, "d_mixed_independent", t1, [1.0] * 6)
    _cell(root, "d_mixed_independent", t2, [3.0] * 6)
    _cell(root, "a_unified", t1, [0.5] * 6, device="cuda")  # scored on t1 only: paired with Base's t1
    _cell(root, "zero", t1, [2.0] * 6)
    _cell(root, "zero", t2, [2.0] * 6)
    _cell(root, "eef_base", t1, [1.5] * 6)
    _cell(root, "eef_base", ex.MM_TASKS[2], [9.0] * 6)  # a task Base lacks: not in the difference
    (root / "b_separate" / t1).mkdir(parents=True)  # a cell still being scored: no row yet
    res = packs_mod.table(root, tmp_path / "out")
    rows = {r["row"]: r for r in res["rows"]}
    assert set(rows) == {"a_unified", "d_mixed_independent", "zero", "eef_base"}
    assert rows["eef_base"]["paired_tasks"] == [t1]
    assert rows["eef_base"]["E_pos"]["diff"] == pytest.approx(50.0)  # 150 - 100 on t1
    assert rows["eef_base"]["E_pos"]["overall"] == pytest.approx(525.0)  # its own row: both its tasks
    assert rows["a_unified"]["E_pos"]["diff"] == pytest.approx(-50.0)  # 50 cm - 100 cm, not - 200 cm
    assert rows["a_unified"]["paired_tasks"] == [t1]
    assert rows["zero"]["E_pos"]["diff"] == pytest.approx(0.0)  # both tasks: 200 cm - mean(100, 300)
    md = (tmp_path / "out" / "results.md").read_text()
    assert "(on 1 task)" in md and f"| a_unified | {t1} | cuda | 6 |" in md


def test_table_resamples_starts_not_episodes(tmp_path):
    """The tasks share their starts: the same errors on a second task add no independent
    evidence, so the interval is that of one task's episodes."""
    packs_mod = load_repo_script("scripts/_stream_score_packs.py")
    t1, t2 = ex.MM_TASKS[:2]
    errs = list(np.random.default_rng(0).uniform(0.5, 3.0, 12))
    one, two = tmp_path / "one", tmp_path / "two"
    _cell(one, "d_mixed_independent", t1, errs)
    _cell(two, "d_mixed_independent", t1, errs)
    _cell(two, "d_mixed_independent", t2, errs)
    a = packs_mod.table(one, tmp_path / "o1")["rows"][0]
    b = packs_mod.table(two, tmp_path / "o2")["rows"][0]
    assert (a["starts"], b["starts"]) == (12, 12) and len(b["tasks"]) == 2
    assert b["E_pos"] == a["E_pos"]
    bad = [{"index": 0, "seed": 1, "range": "short", "pos_error_m": 1.0, "head_error_rad": 0.1,
            "initial_config": {"start_pose": p}} for p in ([0, 0, 0], [1, 0, 0])]
    with pytest.raises(ValueError, match="starts differently"):
        packs_mod.per_start(bad)
