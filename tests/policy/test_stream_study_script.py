"""scripts/_stream_study.py builds one Study in every process: EVAL_TASKS narrows what an `eval`
scores without changing the training data, so a subset is scored from the same trained runs."""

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
