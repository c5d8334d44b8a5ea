"""Masks checked by behaviour, stream isolation, the sigma schedule, cached == uncached."""

import numpy as np
import pytest
import torch
from _inputs import model_inputs
from uniwam_policy.config import get_preset
from uniwam_policy.flow import euler_sample, shift_sigma
from uniwam_policy.model import STREAM_DIMS, UniWAM
from uniwam_policy.objective import training_losses
from uniwam_policy.tokenizer import build_tokenizer

H = 8


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return UniWAM(get_preset("tiny")).eval()


def _clone(inp):
    out = dict(inp)
    out["actions"] = {k: v.clone() for k, v in inp["actions"].items()}
    for k in ("lat_cur", "lat_fut", "state", "act_sigma"):
        out[k] = inp[k].clone()
    return out


@torch.no_grad()
def test_later_action_does_not_change_earlier_outputs(model):
    inp = model_inputs(model.cfg, {"manip": 1, "nav": 1})
    _, ref = model(**inp)
    j = 5
    pert = _clone(inp)
    for s in pert["actions"]:
        pert["actions"][s][:, j:] += 3.0 * torch.randn_like(pert["actions"][s][:, j:])
    _, out = model(**pert)
    for s in ref:
        torch.testing.assert_close(out[s][:, :j], ref[s][:, :j], atol=1e-6, rtol=0)
        assert (out[s][:, j:] - ref[s][:, j:]).abs().max() > 1e-4


@torch.no_grad()
def test_no_causal_flag_lets_later_actions_change_earlier_outputs():
    torch.manual_seed(0)
    cfg = get_preset("tiny").replace(model={"causal_actions": False})
    m = UniWAM(cfg).eval()
    inp = model_inputs(cfg, {"manip": 1, "nav": 1})
    _, ref = m(**inp)
    pert = _clone(inp)
    for s in pert["actions"]:
        pert["actions"][s][:, 5:] += 3.0
    _, out = m(**pert)
    for s in ref:
        assert (out[s][:, :5] - ref[s][:, :5]).abs().max() > 1e-4


@torch.no_grad()
def test_rows_are_independent(model):
    inp = model_inputs(model.cfg, {"manip": 2, "nav": 2})
    vid_ref, ref = model(**inp)
    pert = _clone(inp)
    r = 1  # second manip row: change its image, state, actions, future video
    pert["lat_cur"][r] += 2.0
    pert["lat_fut"][r] += 2.0
    pert["state"][r] += 2.0
    pert["actions"]["manip"][r] += 2.0
    vid, out = model(**pert)
    keep = [0, 2, 3]
    torch.testing.assert_close(vid[keep], vid_ref[keep], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["manip"][0], ref["manip"][0], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["nav"], ref["nav"], atol=1e-6, rtol=0)
    assert (out["manip"][1] - ref["manip"][1]).abs().max() > 1e-4


@torch.no_grad()
def test_current_frame_and_actions_do_not_read_future_frames(model):
    inp = model_inputs(model.cfg, {"manip": 1, "nav": 1})
    captured = []
    hook = model.layers[-1].register_forward_hook(lambda mod, a, o: captured.append(o[0]))
    _, ref = model(**inp)
    pert = _clone(inp)
    pert["lat_fut"] += 5.0 * torch.randn_like(pert["lat_fut"])
    vid_p, out = model(**pert)
    hook.remove()
    n_cur = model.n_tok + model.cfg.model.n_learnable  # V_t and the video learnable tokens
    torch.testing.assert_close(captured[1][:, :n_cur], captured[0][:, :n_cur], atol=1e-6, rtol=0)
    assert (captured[1][:, n_cur:] - captured[0][:, n_cur:]).abs().max() > 1e-4
    for s in ref:  # actions never read future video
        torch.testing.assert_close(out[s], ref[s], atol=1e-6, rtol=0)


def test_nav_only_batch_zero_manip_loss_and_no_manip_gradient(tiny_cfg):
    torch.manual_seed(0)
    m = UniWAM(tiny_cfg)
    tok = build_tokenizer(tiny_cfg.tokenizer)
    batch = tiny_cfg.fake_batch(b_nav=3, b_manip=0)
    out = training_losses(m, tok, batch, tiny_cfg, torch.Generator().manual_seed(0))
    assert out["manip_act"].item() == 0.0 and out["manip_aux"].item() == 0.0
    assert out["nav_act"].item() > 0 and out["video"].item() > 0
    out["loss"].backward()
    for mod in (m.action_enc["manip"], m.action_head["manip"]):
        for p in mod.parameters():
            assert p.grad is None or float(p.grad.abs().max()) == 0.0
    for p in (m.learn_video["manip"], m.learn_action["manip"]):
        assert p.grad is None or float(p.grad.abs().max()) == 0.0
    assert m.action_enc["nav"].weight.grad.abs().max() > 0
    assert m.action_head["nav"].weight.grad.abs().max() > 0


def test_sigma_schedule():
    k = 5.0
    u = torch.linspace(0, 1, 10001, dtype=torch.float64)
    s = shift_sigma(u, k)
    assert float(s[0]) == 0.0 and abs(float(s[-1]) - 1.0) < 1e-12
    assert bool((s[1:] > s[:-1]).all())
    assert abs(float(shift_sigma(torch.tensor(0.5, dtype=torch.float64), k)) - 5 / 6) < 1e-12
    # mean of sigma for u ~ U(0,1): int_0^1 5u/(1+4u) du = 5/4 - 5 ln 5 / 16 ~ 0.7470
    g = torch.Generator().manual_seed(0)
    mc = shift_sigma(torch.rand(200000, generator=g, dtype=torch.float64), k).mean()
    expected = 5 / 4 - 5 * np.log(5) / 16
    assert abs(float(mc) - expected) < 3e-3 and expected > 0.5  # shifted toward high noise
    assert torch.allclose(shift_sigma(u, 1.0), u)  # k = 1 is the identity


@torch.no_grad()
def test_cached_inference_equals_uncached(model):
    cfg = model.cfg
    inp = model_inputs(cfg, {"manip": 2, "nav": 1}, seed=3)
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                "state_valid")}
    g = torch.Generator().manual_seed(1)
    noise = {s: torch.randn(n, cfg.model.horizon, STREAM_DIMS[s], generator=g)
             for s, n in inp["counts"].items()}
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}

    def uncached(x, a_sig):
        return model(actions=x, act_sigma=a_sig, **args)[1]

    cache = model.prefill(**args)

    def cached(x, a_sig):
        return model.action_step(cache, x, a_sig)

    static = model.prefill(**args, reserve=cfg.model.horizon)  # action slots after the context
    assert static.k[0].shape[2] == cache.k[0].shape[2] + cfg.model.horizon

    def cached_static(x, a_sig):
        return model.action_step(static, x, a_sig)

    for P in (0, 3):
        a = euler_sample(uncached, noise, 10, prefix=prefix, prefix_len=P)
        b = euler_sample(cached, noise, 10, prefix=prefix, prefix_len=P)
        c = euler_sample(cached_static, noise, 10, prefix=prefix, prefix_len=P)
        for s in a:
            torch.testing.assert_close(b[s], a[s], atol=1e-5, rtol=0)
            torch.testing.assert_close(c[s], b[s], atol=1e-6, rtol=0)
            if P:
                torch.testing.assert_close(b[s][:, :P], prefix[s][:, :P])
    # a step whose token count does not match the reserved slots is refused by name
    short = {s: v[:, :4] for s, v in noise.items()}
    with pytest.raises(ValueError, match="action slots"):
        model.action_step(static, short, torch.zeros(3, 4))


@torch.no_grad()
def test_static_kv_sampler_equals_default_sampler(model):
    """The sampler's static-KV path (what the compiled CUDA-graph modes run) returns the same
    chunk as the concatenating cache, prefix included, and refuses it without a cache."""
    from uniwam_policy.inference import ActionSampler

    cfg = model.cfg
    tok = build_tokenizer(cfg.tokenizer).eval()
    g = torch.Generator().manual_seed(4)
    counts = {"manip": 1, "nav": 2}
    frame = torch.rand(3, 3, *cfg.tokenizer.canvas_hw, generator=g) * 2 - 1
    ids, tmask = model.text.tokenize(["a", "b c", "d"])
    state, sv = torch.randn(3, cfg.model.state_dim, generator=g), torch.ones(3, dtype=torch.bool)
    noise = {s: torch.randn(n, cfg.model.horizon, STREAM_DIMS[s], generator=g)
             for s, n in counts.items()}
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    ref = ActionSampler(model, tok, 10)
    fast = ActionSampler(model, tok, 10, static_kv=True)
    for P in (0, 2):
        a = ref(counts, frame, ids, tmask, state, sv, noise, prefix, P)
        b = fast(counts, frame, ids, tmask, state, sv, noise, prefix, P)
        for s in a:
            torch.testing.assert_close(b[s], a[s], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="static_kv"):
        ActionSampler(model, tok, 10, use_cache=False, static_kv=True)


@pytest.mark.filterwarnings("ignore:flex_attention called without torch.compile")
@torch.no_grad()
def test_flex_attention_equals_sdpa(model):
    """The FlexAttention path (``flex+cudagraph``) computes the same masked attention as SDPA:
    the step's (Nq, Nk) mask, the cross-attention's (B, 1, 1, Lc) padding mask, compiled too,
    and a whole cached action step of the model."""
    from uniwam_policy.model import attention

    g = torch.Generator().manual_seed(5)
    q, k, v = (torch.randn(3, 2, n, 16, generator=g) for n in (8, 20, 20))
    causal = torch.cat([torch.ones(8, 12, dtype=torch.bool), torch.ones(8, 8).tril().bool()], 1)
    pad = torch.rand(3, 1, 1, 20, generator=g) > 0.4
    pad[..., 0] = True  # every row keeps a key
    flex_c = torch.compile(attention, dynamic=False)
    for mask in (causal, pad, None):
        ref = attention(q, k, v, mask)
        torch.testing.assert_close(attention(q, k, v, mask, "flex"), ref, atol=1e-5, rtol=0)
        torch.testing.assert_close(flex_c(q, k, v, mask, "flex"), ref, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="attention impl must be one of"):
        attention(q, k, v, None, "fa3")
    cfg = model.cfg
    inp = model_inputs(cfg, {"manip": 1, "nav": 2}, seed=6)
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state", "state_valid")}
    x = {s: torch.randn(n, cfg.model.horizon, STREAM_DIMS[s], generator=g) for s, n in inp["counts"].items()}
    a_sig = torch.full((3, cfg.model.horizon), 0.7)
    ref = model.action_step(model.prefill(**args, reserve=cfg.model.horizon), x, a_sig)
    with model.attention_impl("flex"):
        assert all(layer.attn_impl == "flex" for layer in model.layers)
        out = model.action_step(model.prefill(**args, reserve=cfg.model.horizon), x, a_sig)
    assert all(layer.attn_impl == "sdpa" for layer in model.layers)  # restored
    for s in ref:
        torch.testing.assert_close(out[s], ref[s], atol=1e-5, rtol=0)


def _one_row_per_stream(model, seed: int, instructions: list[str], state_valid: list[bool]):
    """A fresh tokenizer, counts {"manip": 1, "nav": 1} and the sampler's inputs after counts:
    (frame, text ids, text mask, state, state_valid, noise, prefix), drawn from ``seed``."""
    cfg = model.cfg
    g = torch.Generator().manual_seed(seed)
    counts = {"manip": 1, "nav": 1}
    frame = torch.rand(2, 3, *cfg.tokenizer.canvas_hw, generator=g) * 2 - 1
    ids, tmask = model.text.tokenize(instructions)
    state, sv = torch.randn(2, cfg.model.state_dim, generator=g), torch.tensor(state_valid)
    noise = {s: torch.randn(n, cfg.model.horizon, STREAM_DIMS[s], generator=g) for s, n in counts.items()}
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    return build_tokenizer(cfg.tokenizer).eval(), counts, (frame, ids, tmask, state, sv, noise, prefix)


@torch.no_grad()
def test_compiled_static_kv_sampler_with_flex_attention_equals_eager(model):
    """What ``flex+cudagraph`` runs, less the CUDA graph: the whole prefill and the whole action
    step each compiled by inductor, attention through FlexAttention, static KV; against the eager
    SDPA sampler (about 50 s of compilation on a 2-core CPU)."""
    from uniwam_policy.inference import ActionSampler

    tok, counts, inputs = _one_row_per_stream(model, 8, ["open the box", "go to the sink"], [True, False])
    ref = ActionSampler(model, tok, 10)(counts, *inputs, 2)
    fast = ActionSampler(model, tok, 10, static_kv=True)
    fast.attn_impl = "flex"
    fast._prefill = torch.compile(model.prefill, dynamic=False)
    fast._step = torch.compile(model.action_step, dynamic=False)
    out = fast(counts, *inputs, 2)
    for s in ref:
        torch.testing.assert_close(out[s], ref[s], atol=1e-5, rtol=0)
    assert all(layer.attn_impl == "sdpa" for layer in model.layers)


@torch.no_grad()
def test_compilefull_sampler_equals_eager_on_cpu(model):
    """``compilefull``, the compiled mode for CPU evaluation (static KV; encoder, whole prefill
    and whole action step each compiled by inductor), returns the eager chunk, prefix included."""
    from uniwam_policy.inference import ActionSampler

    tok, counts, inputs = _one_row_per_stream(model, 9, ["pick up the cup", "go to the table"], [True, True])
    fast = ActionSampler(model, tok, 10, mode="compilefull")
    assert fast.static_kv and fast.attn_impl == "sdpa" and not fast.pdl  # PDL: CUDA sm90+ only
    first = fast(counts, *inputs, 0)
    for P in (0, 3):
        ref = ActionSampler(model, tok, 10)(counts, *inputs, P)
        out = fast(counts, *inputs, P)
        for s in ref:
            torch.testing.assert_close(out[s], ref[s], atol=1e-5, rtol=0)
    # the packed copy of the context K/V weights follows the model's: weights loaded after the
    # sampler was built are the ones it runs
    before = {k: v.clone() for k, v in model.state_dict().items()}
    changed = {k: (v + 0.3 * torch.randn_like(v)) if ".ck." in k or ".cv." in k else v
               for k, v in before.items()}
    try:
        model.load_state_dict(changed)
        ref = ActionSampler(model, tok, 10)(counts, *inputs, 0)
        out = fast(counts, *inputs, 0)
        for s in ref:
            assert (ref[s] - first[s]).abs().max() > 1e-3  # the change matters
            torch.testing.assert_close(out[s], ref[s], atol=1e-5, rtol=0)
    finally:
        model.load_state_dict(before)


def test_pdl_is_refused_where_it_cannot_run(model):
    """Programmatic dependent launch is the compiled CUDA modes' default on sm90+; asked for on
    this CPU, or in a mode without inductor's whole graphs, the error names mode and device."""
    from uniwam_policy.inference import ActionSampler, pdl_supported

    tok = build_tokenizer(model.cfg.tokenizer).eval()
    assert not pdl_supported(torch.device("cpu"))
    assert not ActionSampler(model, tok, 10, mode="compilefull").pdl
    for mode in ("compilefull", "eager"):
        with pytest.raises(ValueError, match=f"pdl=True needs .*got mode '{mode}' on cpu"):
            ActionSampler(model, tok, 10, mode=mode, pdl=True)
