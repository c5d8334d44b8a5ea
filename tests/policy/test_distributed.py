"""Multi-process training on CPU/gloo (issue 8): 2-process torchrun runs of the tiny preset
(DDP and FSDP) match a 1-process run with the same global batch step by step, a rank that
draws no manipulation row works, and training resumes from distributed checkpoints
(DDP -> FSDP and FSDP -> DDP)."""

import json
import os

import pytest
import torch
from _torchrun import ARGS, torchrun, train_log
from safetensors.torch import load_file
from uniwam_policy.config import get_preset
from uniwam_policy.data import InMemorySource, collate, compute_norm_stats, synthetic_episodes
from uniwam_policy.distributed import (
    StepModule,
    _slice_noise,
    draw_global_batch,
    draw_global_noise,
    rank_rows,
    sharded_training_losses,
)
from uniwam_policy.model import UniWAM
from uniwam_policy.objective import training_losses
from uniwam_policy.sampler import StreamSampler
from uniwam_policy.tokenizer import build_tokenizer
from uniwam_policy.train import main

KEYS = ("loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux")



@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """single: 4 steps in one process. ddp: DDP 0 -> 2, then FSDP resumes it 2 -> 4.
    fsdp: FSDP 0 -> 2, then DDP resumes it 2 -> 4 (checkpoints are world/strategy agnostic)."""
    single = str(tmp_path_factory.mktemp("single"))
    ddp = str(tmp_path_factory.mktemp("ddp"))
    fsdp = str(tmp_path_factory.mktemp("fsdp"))
    assert main(ARGS + ["--steps", "4", "--out", single]) == 0
    torchrun(ddp, 2, "--strategy", "ddp")
    w2 = load_file(os.path.join(ddp, "model.safetensors"))
    torchrun(fsdp, 2, "--strategy", "fsdp")
    torchrun(ddp, 4, "--strategy", "fsdp")
    torchrun(fsdp, 4, "--strategy", "ddp")
    return single, ddp, fsdp, w2


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-5 * max(abs(a), abs(b)) + 1e-7


def test_two_process_ddp_matches_single_process(runs):
    single, ddp, _, w2 = runs
    ref, got = train_log(single), train_log(ddp)
    assert [r["step"] for r in got] == [1, 2, 3, 4]
    for r, g in zip(ref, got, strict=True):
        assert g["world_size"] == 2
        assert (g["n_nav"], g["n_manip"]) == (r["n_nav"], r["n_manip"])  # same samples
        for k in KEYS:
            assert _close(r[k], g[k]), (r["step"], k, r[k], g[k])
    wr = load_file(os.path.join(single, "model.safetensors"))
    wd = load_file(os.path.join(ddp, "model.safetensors"))
    assert any(not torch.equal(w2[k], wd[k]) for k in wd if k.startswith("model."))
    for k in wr:
        torch.testing.assert_close(wd[k], wr[k], atol=1e-5, rtol=1e-4)
    st = json.load(open(os.path.join(ddp, "train_state.json")))
    assert st["step"] == 4 and st["world_size"] == 2 and st["strategy"] == "fsdp"


def test_rank_without_manip_rows(runs):
    got = train_log(runs[1])
    # rank 0 holds the packed manip rows, so rank 1 had none while the global batch had both
    mixed = [g for g in got if g["n_manip"] and g["rank0_rows"]["manip"] == g["n_manip"]
             and g["n_nav"]]
    assert mixed, got
    assert any(g["n_manip"] == 0 for g in got)  # and a step where no rank had any


def test_fsdp_then_ddp_resume_from_distributed_checkpoint(runs):
    single, _, fsdp, _ = runs
    ref, got = train_log(single), train_log(fsdp)
    assert [r["step"] for r in got] == [1, 2, 3, 4]
    for r, g in zip(ref, got, strict=True):
        for k in KEYS:
            assert _close(r[k], g[k]), (r["step"], k, r[k], g[k])
    st = json.load(open(os.path.join(fsdp, "train_state.json")))
    assert st["step"] == 4 and st["strategy"] == "ddp"
    files = os.listdir(fsdp)
    assert not [f for f in files if f.endswith((".pt", ".pth", ".pkl", ".bin", ".metadata"))]
    wr = load_file(os.path.join(single, "model.safetensors"))
    wf = load_file(os.path.join(fsdp, "model.safetensors"))
    assert set(wr) == set(wf)
    for k in wr:
        torch.testing.assert_close(wf[k], wr[k], atol=1e-5, rtol=1e-4)


def test_sharded_losses_equal_objective_in_one_process():
    """The per-rank loss with the global noise drawn up front is objective.training_losses."""
    import numpy as np

    cfg = get_preset("tiny")
    torch.manual_seed(0)
    src = InMemorySource(synthetic_episodes(2, 2, 40, seed=0, hw=cfg.tokenizer.canvas_hw))
    stats = compute_norm_stats([src], cfg)
    sampler = StreamSampler([src], cfg)
    model, tok = UniWAM(cfg), build_tokenizer(cfg.tokenizer).eval()
    picks, counts = draw_global_batch(sampler, np.random.default_rng([0, 0]), 4)
    ref_batch = collate(sampler.sample(np.random.default_rng([0, 0]), 4), cfg, stats)
    assert ref_batch["counts"] == counts
    ref = training_losses(model, tok, ref_batch, cfg, torch.Generator().manual_seed(5))
    lo, hi = rank_rows(4, 1, 0)
    noise = _slice_noise(draw_global_noise(cfg, counts, torch.Generator().manual_seed(5)),
                         counts, lo, hi)
    got = sharded_training_losses(StepModule(model), model, tok, ref_batch, cfg, noise, "cpu")
    for k in KEYS:
        torch.testing.assert_close(got[k], ref[k], rtol=1e-6, atol=1e-7)


def test_rerunning_a_finished_distributed_run_leaves_its_files_untouched(runs):
    fsdp = runs[2]
    before = {f: os.stat(os.path.join(fsdp, f)).st_mtime_ns for f in os.listdir(fsdp)}
    torchrun(fsdp, 4, "--strategy", "ddp")  # already at step 4: every rank returns at once
    assert {f: os.stat(os.path.join(fsdp, f)).st_mtime_ns for f in os.listdir(fsdp)} == before


def test_rank_rows_split():
    assert [rank_rows(5, 2, r) for r in range(2)] == [(0, 3), (3, 5)]
    with pytest.raises(ValueError):
        rank_rows(1, 2, 0)
