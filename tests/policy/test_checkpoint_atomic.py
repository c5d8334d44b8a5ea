"""A checkpoint save is all-or-nothing: a kill between its files leaves the old checkpoint (a
resume then matches an uninterrupted run), a kill after its commit point is finished on the
next load, and a resume refuses another --seed."""

import json
import os

import pytest
import torch
import uniwam_policy.checkpoint as ckpt
from _torchrun import ARGS
from safetensors.torch import load_file
from uniwam_policy.checkpoint import has_checkpoint, load_checkpoint, save_checkpoint
from uniwam_policy.train import main

RUN = ARGS + ["--steps", "6", "--ckpt-every", "2"]


class Killed(BaseException):
    pass


def _step(path) -> int:
    return json.load(open(os.path.join(path, "train_state.json")))["step"]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    b = str(tmp_path_factory.mktemp("straight"))
    assert main(RUN + ["--out", b]) == 0
    return b


def test_kill_between_checkpoint_files_then_resume_matches_uninterrupted(straight, tmp_path,
                                                                          monkeypatch):
    a = str(tmp_path / "killed")
    real = ckpt._atomic_json

    def killed_at_step_4(path, obj):  # the process dies as train_state.json of step 4 is due
        if os.path.basename(path) == "train_state.json" and obj.get("step") == 4:
            raise Killed
        real(path, obj)

    monkeypatch.setattr(ckpt, "_atomic_json", killed_at_step_4)
    with pytest.raises(Killed):
        main(RUN + ["--out", a])
    monkeypatch.undo()
    assert has_checkpoint(a) and _step(a) == 2  # still the whole step-2 checkpoint
    assert main(RUN + ["--out", a]) == 0  # resumes 2 -> 6
    assert _step(a) == 6 and not os.path.exists(os.path.join(a, ".checkpoint.tmp"))
    wa, wb = (load_file(os.path.join(p, "model.safetensors")) for p in (a, straight))
    assert set(wa) == set(wb)
    for k in wb:
        torch.testing.assert_close(wa[k], wb[k], atol=1e-5, rtol=1e-4)
    oa, ob = (load_file(os.path.join(p, "optimizer.safetensors")) for p in (a, straight))
    for k in ob:
        torch.testing.assert_close(oa[k], ob[k], atol=1e-5, rtol=1e-4)


def test_resume_with_another_seed_is_refused(straight):
    before = os.stat(os.path.join(straight, "model.safetensors")).st_mtime_ns
    with pytest.raises(ValueError, match="--seed 0, not --seed 1"):
        main(RUN + ["--steps", "8", "--seed", "1", "--out", straight])
    with pytest.raises(ValueError, match="--seed 0, not --seed 1"):  # also when already done
        main(RUN + ["--seed", "1", "--out", straight])
    assert _step(straight) == 6
    assert os.stat(os.path.join(straight, "model.safetensors")).st_mtime_ns == before


def _tiny(seed: int):
    from uniwam_policy.config import get_preset
    from uniwam_policy.data import InMemorySource, compute_norm_stats, synthetic_episodes
    from uniwam_policy.model import UniWAM
    from uniwam_policy.tokenizer import build_tokenizer

    cfg = get_preset("tiny")
    torch.manual_seed(seed)
    stats = compute_norm_stats([InMemorySource(synthetic_episodes(1, 1, 24, seed=0))], cfg)
    return UniWAM(cfg), build_tokenizer(cfg.tokenizer), cfg, stats


def test_kill_after_the_commit_is_finished_on_load(tmp_path, monkeypatch):
    path = str(tmp_path)
    model, tok, cfg, stats = _tiny(0)
    opt = torch.optim.AdamW(model.parameters())
    for p in model.parameters():
        p.grad = torch.ones_like(p)
    opt.step()
    save_checkpoint(path, model, tok, cfg, stats, {"step": 1}, opt)
    assert os.path.isfile(os.path.join(path, "optimizer.safetensors"))
    new, *_ = _tiny(1)
    monkeypatch.setattr(ckpt, "_roll_forward", lambda p: None)  # killed right after the commit
    save_checkpoint(path, new, tok, cfg, stats, {"step": 2})  # this one has no optimizer state
    monkeypatch.undo()
    commit = os.path.join(path, ".checkpoint.new")
    os.replace(os.path.join(commit, "model.safetensors"), os.path.join(path, "model.safetensors"))
    assert not has_checkpoint(path)  # new weights, old train_state: not a checkpoint yet
    got, _, _, _, state = load_checkpoint(path)
    assert state == {"step": 2} and has_checkpoint(path) and not os.path.exists(commit)
    for k, v in new.state_dict().items():
        assert torch.equal(got.state_dict()[k], v), k
    assert not os.path.exists(os.path.join(path, "optimizer.safetensors"))  # stale: removed
    assert not os.path.exists(os.path.join(path, "optimizer.json"))


def test_a_leftover_temporary_folder_is_ignored_and_cleaned(tmp_path):
    path = str(tmp_path)
    model, tok, cfg, stats = _tiny(0)
    save_checkpoint(path, model, tok, cfg, stats, {"step": 1})
    stage = os.path.join(path, ".checkpoint.tmp")
    os.makedirs(stage)
    open(os.path.join(stage, "model.safetensors"), "wb").write(b"half written")
    assert has_checkpoint(path) and load_checkpoint(path)[4] == {"step": 1}
    save_checkpoint(path, model, tok, cfg, stats, {"step": 2})
    assert load_checkpoint(path)[4] == {"step": 2} and not os.path.exists(stage)
    assert sorted(os.listdir(path)) == ["config.json", "model.safetensors", "norm_stats.json",
                                        "train_state.json"]
