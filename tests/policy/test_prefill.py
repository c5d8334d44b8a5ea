"""The two-stream prefill (``uniwam_policy.prefill``) returns the cache of ``UniWAM.prefill``.

On this CPU its phases run one after another; what is checked is the decomposition (the
layer split into the experts' QKV, the joint attention and the experts' outputs, the last
layer's dead outputs skipped), with and without inductor."""

import dataclasses

import pytest
import torch
from _inputs import model_inputs
from uniwam_policy.config import get_preset
from uniwam_policy.model import UniWAM
from uniwam_policy.prefill import TwoStreamPrefill


def _model(**over):
    cfg = get_preset("tiny")
    if over:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **over))
    torch.manual_seed(0)
    return UniWAM(cfg).eval()


def _args(m):
    inp = model_inputs(m.cfg, {"manip": 2, "nav": 1}, seed=3)
    inp["text_mask"][0, 5:] = False  # a padded instruction
    return inp, {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                     "state_valid")}


def _same_cache(a, b, atol):
    for name in ("k", "v", "ck", "cv"):
        for i, (x, y) in enumerate(zip(getattr(a, name), getattr(b, name), strict=True)):
            assert (x is None) == (y is None), f"{name}[{i}]"
            if x is not None:
                torch.testing.assert_close(y, x, atol=atol, rtol=0, msg=f"{name}[{i}]")
    assert a.n_ctx == b.n_ctx and a.counts == b.counts
    assert torch.equal(a.ctx_mask, b.ctx_mask)


@pytest.mark.parametrize("over", [{}, {"action_cross_attn": False}, {"arch": "concat"},
                                  {"causal_actions": False, "qk_norm": False}])
@torch.no_grad()
def test_two_stream_prefill_equals_the_model_prefill(over):
    m = _model(**over)
    inp, args = _args(m)
    R = m.action_tokens(m.cfg.model.horizon)
    packed = m.pack_context_kv()
    ref = m.prefill(**args, reserve=R, ctx_kv=packed)
    got = TwoStreamPrefill(m, compile=False)(**args, reserve=R, ctx_kv=packed)
    _same_cache(ref, got, 1e-6)
    assert got.k[0].shape[2] == ref.n_ctx + R
    no_slots = TwoStreamPrefill(m, compile=False)(**args, ctx_kv=packed)
    _same_cache(m.prefill(**args, ctx_kv=packed), no_slots, 1e-6)


@torch.no_grad()
def test_after_layer_sees_each_layers_final_kv_in_order():
    """The hook the sampler's overlapped first step waits on: called once a layer, in order,
    with the very K/V tensors the returned cache holds for that layer."""
    m = _model()
    inp, args = _args(m)
    seen = []
    got = TwoStreamPrefill(m, compile=False)(
        **args, reserve=m.action_tokens(m.cfg.model.horizon), ctx_kv=m.pack_context_kv(),
        after_layer=lambda i, k, v: seen.append((i, k, v)))
    assert [i for i, _, _ in seen] == list(range(len(m.layers)))
    for i, k, v in seen:
        assert k is got.k[i] and v is got.v[i], f"layer {i}"


@torch.no_grad()
def test_compiled_sampler_with_the_two_stream_prefill_equals_eager():
    """``ActionSampler(mode="compilefull", prefill_streams=True)``: each prefill phase compiled
    once for all layers (about 40 s of compilation on a 2-core CPU with the encoder and the
    step); its cache is the model's prefill, and its chunk (prefix included) the eager one."""
    from uniwam_policy.inference import ActionSampler
    from uniwam_policy.model import STREAM_DIMS
    from uniwam_policy.tokenizer import build_tokenizer

    m = _model()
    cfg = m.cfg
    tok = build_tokenizer(cfg.tokenizer).eval()
    g = torch.Generator().manual_seed(4)
    counts = {"manip": 1, "nav": 1}
    frame = torch.rand(2, 3, *cfg.tokenizer.canvas_hw, generator=g) * 2 - 1
    ids, tmask = m.text.tokenize(["open the drawer", "go to the door"])
    state, sv = torch.randn(2, cfg.model.state_dim, generator=g), torch.tensor([True, False])
    noise = {s: torch.randn(n, cfg.model.horizon, STREAM_DIMS[s], generator=g)
             for s, n in counts.items()}
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    fast = ActionSampler(m, tok, 10, mode="compilefull", prefill_streams=True)
    assert isinstance(fast._prefill, TwoStreamPrefill)
    ref = ActionSampler(m, tok, 10)(counts, frame, ids, tmask, state, sv, noise, prefix, 2)
    out = fast(counts, frame, ids, tmask, state, sv, noise, prefix, 2)
    for s in ref:
        torch.testing.assert_close(out[s], ref[s], atol=1e-5, rtol=0)
    lat = tok.encode_current(frame)
    R = m.action_tokens(cfg.model.horizon)
    _same_cache(m.prefill(counts, lat, ids, tmask, state, sv, reserve=R),
                fast.prefill(counts, lat, ids, tmask, state, sv, reserve=R), 1e-5)


def test_two_stream_prefill_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="arch 'separate'"):
        TwoStreamPrefill(_model(arch="separate"))
    with pytest.raises(ValueError, match=r"n_learnable > 0"):
        TwoStreamPrefill(_model(n_learnable=0))
    m = _model()
    _, args = _args(m)
    with pytest.raises(ValueError, match=r"ctx_kv=model.pack_context_kv\(\)"):
        TwoStreamPrefill(m, compile=False)(**args)
    from uniwam_policy.inference import ActionSampler
    from uniwam_policy.tokenizer import build_tokenizer

    tok = build_tokenizer(m.cfg.tokenizer).eval()
    with pytest.raises(ValueError, match="prefill_streams=True is for the compiled static-KV "
                                         "modes .*not 'eager'"):
        ActionSampler(m, tok, mode="eager", prefill_streams=True)
    # the first Euler step beside the prefill needs the fused step and the two-stream prefill
    for mode, streams in (("compilefull", True), ("eager", None)):
        with pytest.raises(ValueError, match=f"overlap_first_step=True needs mode "
                                             f"'fused\\+cudagraph'.*got mode '{mode}'"):
            ActionSampler(m, tok, mode=mode, prefill_streams=streams, overlap_first_step=True)
    assert not ActionSampler(m, tok, mode="compilefull").overlap_first_step


def test_ffn_gelu_epilogue_computes_the_experts_ffn():
    """The CUDA prefill's FFN (up projection, bias and tanh GELU in one cuBLASLt call) wires
    the weights as ``ex.ffn`` does. On this CPU ``_addmm_activation`` applies the exact GELU,
    which differs from the tanh one by at most 5e-4, so the bound is that gap carried through
    the down projection; a missing bias or a transposed weight misses it by orders."""
    from uniwam_policy.prefill import ffn_gelu_epilogue

    m = _model()
    ex = m.layers[0].video
    with torch.no_grad():
        for p in ex.ffn.parameters():
            p.normal_(0.0, 0.3)
        h = torch.randn(2, 5, ex.ffn[0].in_features)
        ref = ex.ffn(h)
        got = ffn_gelu_epilogue(ex, h)
        assert got.shape == ref.shape
        gap = float((got - ref).abs().max())
        assert gap < 1e-3 * float(ref.abs().max()), gap
        bias = ex.ffn[0].bias.clone()
        ex.ffn[0].bias.zero_()  # the check can fail: the up projection without its bias
        assert float((ffn_gelu_epilogue(ex, h) - ref).abs().max()) > 100 * gap
        ex.ffn[0].bias.copy_(bias)


def test_additive_mask_is_the_bool_mask_as_an_aligned_bias():
    """The two-stream prefill hands SDPA this bias instead of its bool masks: the same
    attention, and row strides of a multiple of 16 elements (so SDPA's fused kernels take it
    without padding a copy each call); a wrong fill value or a dropped mask would fail."""
    from uniwam_policy.prefill import additive_mask

    g = torch.Generator().manual_seed(0)
    mask = torch.rand(2, 1, 5, 33, generator=g) > 0.4
    mask[..., 0] = True  # every query reads something
    bias = additive_mask(mask, torch.float32)
    assert bias.shape == mask.shape and bias.stride(-2) % 16 == 0 and bias.stride(-1) == 1
    assert torch.equal(bias == 0, mask) and torch.isneginf(bias[~mask]).all()
    q, k, v = (torch.randn(2, 3, n, 8, generator=g) for n in (5, 33, 33))
    ref = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    got = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    torch.testing.assert_close(got, ref, atol=1e-6, rtol=0)
    assert not torch.allclose(ref, torch.nn.functional.scaled_dot_product_attention(q, k, v))
