"""Multi-process training of the architecture variants and ablations (uniwam_policy.variants):
the distributed objective follows ``model.layout`` like ``objective.training_losses`` for every
name; a rank without rows of a stream keeps that stream's parameters (for ``b_separate`` its
action DiT) in the graph with zero gradients; and 2-process gloo runs of ``b_separate`` (DDP,
then FSDP resuming its checkpoint) and ``a_unified`` (DDP) match a 1-process run with the same
global batch step by step (as tests/policy/test_distributed.py does for the default)."""

import json
import os

import pytest
import torch
from _torchrun import ARGS as BASE_ARGS
from _torchrun import torchrun, train_log
from safetensors.torch import load_file
from uniwam_policy.config import STREAMS, get_preset
from uniwam_policy.data import fake_batch
from uniwam_policy.distributed import (
    StepModule,
    _slice_noise,
    draw_global_noise,
    rank_rows,
    sharded_training_losses,
    stream_params,
)
from uniwam_policy.model import UniWAM
from uniwam_policy.objective import training_losses
from uniwam_policy.tokenizer import build_tokenizer
from uniwam_policy.train import main
from uniwam_policy.variants import NAMES, apply

KEYS = ("loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux")
ARCHS = ("d_mixed_independent", "a_unified", "b_separate", "c_concat")


@pytest.fixture(scope="module")
def tokenizer():
    torch.manual_seed(0)
    return build_tokenizer(get_preset("tiny").tokenizer).eval()


def _model(cfg):
    torch.manual_seed(0)
    return UniWAM(cfg)


def _sharded(model, tok, batch, cfg, seed):
    counts = batch["counts"]
    lo, hi = rank_rows(sum(counts.values()), 1, 0)
    noise = _slice_noise(draw_global_noise(cfg, counts, torch.Generator().manual_seed(seed)),
                         counts, lo, hi)
    return sharded_training_losses(StepModule(model), model, tok, batch, cfg, noise, "cpu")


def _grads(model):
    return {n: (None if p.grad is None else p.grad.clone()) for n, p in model.named_parameters()}


CASES = [(name, (2, 2)) for name in NAMES]  # every layout and width, both streams present
CASES += [(name, c) for name in ARCHS for c in ((0, 3), (3, 0))]  # (n_nav, n_manip): one absent


@pytest.mark.parametrize(("name", "counts"), CASES,
                         ids=[f"{n}-nav{c[0]}-manip{c[1]}" for n, c in CASES])
def test_sharded_losses_and_grads_equal_objective(name, counts, tokenizer):
    """One process: the per-rank objective with the global noise drawn up front gives the losses
    and gradients of ``objective.training_losses`` (for every layout); the parameters of a
    stream without rows get a zero gradient instead of none, and they are exactly
    ``stream_params``."""
    cfg = apply(get_preset("tiny"), name)
    n_nav, n_manip = counts
    batch = fake_batch(cfg, b_nav=n_nav, b_manip=n_manip, seed=1)
    ref_m, got_m = _model(cfg), _model(cfg)
    ref = training_losses(ref_m, tokenizer, batch, cfg, torch.Generator().manual_seed(5))
    got = _sharded(got_m, tokenizer, batch, cfg, 5)
    for k in KEYS:
        torch.testing.assert_close(got[k], ref[k], rtol=1e-6, atol=1e-7, msg=k)
    ref["loss"].backward()
    got["loss"].backward()
    gr, gg = _grads(ref_m), _grads(got_m)
    absent = [s for s in STREAMS if batch["counts"][s] == 0]
    only = {id(p) for s in absent for p in stream_params(got_m, s)}
    names_only = {n for n, p in got_m.named_parameters() if id(p) in only}
    assert {n for n, g in gr.items() if g is None} == names_only
    for n, g in gg.items():
        assert g is not None, n  # every parameter is in the graph (DDP, unused-free)
        if n in names_only:
            assert not g.any(), n
        else:
            torch.testing.assert_close(g, gr[n], rtol=1e-5, atol=1e-8, msg=n)


def test_separate_rank_without_a_stream_keeps_its_action_dit(tokenizer):
    """b_separate: both action DiTs are per-stream; a manip-only rank still reaches every
    parameter of the nav DiT (all layers), through the layer hooks, with zero gradient."""
    cfg = apply(get_preset("tiny"), "b_separate")
    model = _model(cfg)
    batch = fake_batch(cfg, b_nav=0, b_manip=2, seed=2)
    _sharded(model, tokenizer, batch, cfg, 3)["loss"].backward()
    nav_layers = [p for layer in model.layers for p in layer.action["nav"].parameters()]
    assert len(nav_layers) > 10
    assert all(p.grad is not None and not p.grad.any() for p in nav_layers)
    manip_layers = [p for layer in model.layers for p in layer.action["manip"].parameters()]
    assert any(p.grad.any() for p in manip_layers)
    # the hooks only act inside StepModule's forward: a bare forward is untouched
    assert model.layers[0]._forward_hooks and not StepModule(model)._absent


# --------------------------------------------------------------------------------------------
# 2-process gloo runs (the pattern of tests/policy/test_distributed.py)
# --------------------------------------------------------------------------------------------
ARGS = [*BASE_ARGS[:BASE_ARGS.index("--tokenizer-steps") + 1], "0",  # tokenizer: stats only
        *BASE_ARGS[BASE_ARGS.index("--tokenizer-steps") + 2:]]
# torchrun runs of each variant (each one resumes the last). Seed 0 packs (manip 2 | nav 2) at
# steps 1, 2 and 4, so rank 0 has no nav row and rank 1 no manip row, and step 3 has no manip
# row at all (those parameters get no gradient, as in one process). b_separate: DDP for steps
# 1-2, then FSDP resumes its checkpoint for steps 3-4 (layer experts kept in the graph under
# both wrappers); a_unified: DDP for steps 1-3.
RUNS = {"b_separate": [(2, "ddp"), (4, "fsdp")], "a_unified": [(3, "ddp")]}


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-5 * max(abs(a), abs(b)) + 1e-7


@pytest.mark.slow
@pytest.mark.parametrize("variant", list(RUNS))
def test_two_process_variant_matches_single_process(variant, tmp_path):
    """2 processes (gloo) with global batch 4 = 1 process with batch 4, step by step."""
    steps = RUNS[variant][-1][0]
    single, dist = str(tmp_path / "single"), str(tmp_path / "dist")
    assert main(ARGS + ["--variant", variant, "--steps", str(steps), "--out", single]) == 0
    for n, strategy in RUNS[variant]:
        torchrun(dist, n, "--strategy", strategy, "--variant", variant, args=ARGS)
    ref, got = train_log(single), train_log(dist)
    assert [r["step"] for r in got] == list(range(1, steps + 1))
    for r, g in zip(ref, got, strict=True):
        assert g["world_size"] == 2
        assert (g["n_nav"], g["n_manip"]) == (r["n_nav"], r["n_manip"])  # same samples
        for k in KEYS:
            assert _close(r[k], g[k]), (r["step"], k, r[k], g[k])
    # under each wrapper: a step where rank 0 held only manip rows and rank 1 only nav rows
    n0 = 0
    for n, _ in RUNS[variant]:
        assert any(g["rank0_rows"] == {"manip": g["n_manip"], "nav": 0} and g["n_nav"]
                   for g in got[n0:n])
        n0 = n
    assert any(g["n_manip"] == 0 for g in got)  # and a step without any manip row
    wr = load_file(os.path.join(single, "model.safetensors"))
    wd = load_file(os.path.join(dist, "model.safetensors"))
    assert set(wr) == set(wd)
    for k in wr:
        torch.testing.assert_close(wd[k], wr[k], atol=1e-5, rtol=1e-4, msg=k)
    cfg = json.load(open(os.path.join(dist, "config.json")))
    assert cfg["name"] == f"tiny+{variant}"
    st = json.load(open(os.path.join(dist, "train_state.json")))
    assert st["variants"] == [variant] and st["world_size"] == 2 and st["step"] == steps
    assert st["strategy"] == RUNS[variant][-1][1]
