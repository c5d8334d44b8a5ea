"""Checks of ``uniwam_policy.fused`` run under Triton's CPU interpreter.

``TRITON_INTERPRET=1`` must be set before triton decorates the kernels, so ``test_fused.py``
runs this file in a subprocess: ``python _fused_interp.py CASE``. Exits non-zero on failure."""

from __future__ import annotations

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _inputs import model_inputs  # noqa: E402
from uniwam_policy.config import get_preset  # noqa: E402
from uniwam_policy.flow import euler_sample  # noqa: E402
from uniwam_policy.fused import Blocks, FusedActionStep  # noqa: E402
from uniwam_policy.model import UniWAM  # noqa: E402

COUNTS = {"manip": 2, "nav": 1}


def _setup(model_over: dict | None = None, seed: int = 0, counts: dict | None = None):
    cfg = get_preset("tiny")
    if model_over:
        cfg = cfg.replace(model=model_over)
    torch.manual_seed(seed)
    m = UniWAM(cfg).eval()
    with torch.no_grad():  # O(1) velocities, so an absolute tolerance means something
        for head in m.action_head.values():
            head.weight.normal_(0.0, 0.3)
        for name, p in m.layers.named_parameters():  # the model starts them at zero / one
            if ".action." in f".{name}" and name.endswith("bias"):
                p.normal_(0.0, 0.2)
            elif ".action." in f".{name}" and "norm" in name:  # q/k RMSNorm, cross LayerNorm
                p.normal_(1.0, 0.3)
    inp = model_inputs(cfg, counts or COUNTS, seed=3)
    inp["text_mask"][0, 5:] = False  # a padded instruction: the cross-attention key mask
    inp["text_mask"][-1, 1:] = False
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                "state_valid")}
    return cfg, m, inp, args


@torch.no_grad()
def check_step(model_over: dict | None, blocks: Blocks | None, repeatable: bool = True,
               packed: bool = False) -> None:
    """One step equals the model's own action step, and so do the cache slots it writes.
    ``packed``: the fused step's cache comes from the prefill with all layers' context K/V in
    one GEMM, as the sampler runs it (the cross K/V are then strided views of that output)."""
    cfg, m, inp, args = _setup(model_over)
    H = cfg.model.horizon
    ref_cache = m.prefill(**args, reserve=H)
    cache = m.prefill(**args, reserve=H, ctx_kv=m.pack_context_kv() if packed else None)
    if packed:
        assert not cache.ck[0].is_contiguous()
    sig = torch.full((3, H), 0.6)
    sig[:, :2] = 0.0  # a committed prefix: clean tokens, another modulation
    ref = m.action_step(ref_cache, inp["actions"], sig)
    step = FusedActionStep(m, blocks)
    out = step(cache, inp["actions"], sig)
    for s in ref:
        scale = float(ref[s].abs().max())
        assert scale > 0.1, f"{s}: velocity scale {scale} too small to test against"
        err = float((out[s] - ref[s]).abs().max())
        assert err < 2e-5 * max(1.0, scale), f"{s}: fused vs eager max |diff| {err}"
    for i, (a, b) in enumerate(zip(ref_cache.k + ref_cache.v, cache.k + cache.v, strict=True)):
        err = float((a - b).abs().max())
        assert err < 2e-5, f"KV buffer {i}: fused vs eager max |diff| {err}"
    if repeatable:  # split-K sums in a fixed order: bitwise repeatable
        again = step(cache, inp["actions"], sig)
        for s in out:
            assert torch.equal(again[s], out[s]), f"{s}: a second call differs"


@torch.no_grad()
def check_wait_layer() -> None:
    """The step reads no layer's self-attention K/V before ``wait_layer(i)``, and nothing of
    the cache before ``wait_layer(0)`` (which also stands for the context mask and all layers'
    cross-attention K/V, made before the prefill's layers): it runs on a cache of garbage that
    the hook fills in layer by layer, as the overlapped prefill does on its stream, and still
    equals the step on the whole cache."""
    cfg, m, inp, args = _setup()
    H = cfg.model.horizon
    sig = torch.full((3, H), 0.6)
    true = m.prefill(**args, reserve=H)
    ref = FusedActionStep(m)(m.prefill(**args, reserve=H), inp["actions"], sig)
    cache = m.prefill(**args, reserve=H)
    order = []

    def scramble():
        for t in (*cache.k, *cache.v, *cache.ck, *cache.cv):
            t.normal_(0.0, 3.0)
        cache.ctx_mask.fill_(True)

    def fill(i):
        order.append(i)
        cache.k[i].copy_(true.k[i])
        cache.v[i].copy_(true.v[i])
        if i == 0:
            cache.ctx_mask.copy_(true.ctx_mask)
            for a, b in zip(cache.ck + cache.cv, true.ck + true.cv, strict=True):
                a.copy_(b)

    scramble()
    out = FusedActionStep(m)(cache, inp["actions"], sig, wait_layer=fill)
    assert order == list(range(len(m.layers))), order
    for s in ref:
        err = float((out[s] - ref[s]).abs().max())
        assert err < 2e-5, f"{s}: filled-in-layer-by-layer vs whole cache max |diff| {err}"
    # and the check can fail: a hook that fills layer i one layer late changes the result
    scramble()
    late = FusedActionStep(m)(cache, inp["actions"], sig,
                              wait_layer=lambda i: fill(max(i - 1, 0)))
    assert max(float((late[s] - ref[s]).abs().max()) for s in ref) > 1e-3


@torch.no_grad()
def check_euler() -> None:
    """The sampler loop (prefix re-imposed each step) over the fused step equals the eager one;
    the step's input and output work compiled by inductor, as the sampler runs it."""
    cfg, m, inp, args = _setup()
    H = cfg.model.horizon
    ref_cache, cache = m.prefill(**args, reserve=H), m.prefill(**args, reserve=H)
    noise = {s: torch.randn_like(v) for s, v in inp["actions"].items()}
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    step = FusedActionStep(m, compile_io=True)
    a = euler_sample(lambda x, sg: m.action_step(ref_cache, x, sg), noise, 3, prefix=prefix,
                     prefix_len=2)
    b = euler_sample(lambda x, sg: step(cache, x, sg), noise, 3, prefix=prefix, prefix_len=2)
    for s in a:
        err = float((a[s] - b[s]).abs().max())
        assert err < 5e-5, f"{s}: 3-step Euler fused vs eager max |diff| {err}"


@torch.no_grad()
def check_integrate() -> None:
    """``integrate`` (every Euler step's layers, the work between steps as one I/O kernel)
    equals the eager sampler loop over the model's own step, with a committed prefix, for
    both streams packed and for one stream alone; a wrong prefix length changes the result
    (so the prefix is really imposed by the kernel), and bad shapes are refused."""
    from uniwam_policy.flow import inference_sigmas

    # both streams with the default tiles and with every residual GEMM in several splits (the
    # last one's partials added by the I/O kernel), then fp32-atomic split-K; one stream
    for counts, blocks in ((COUNTS, Blocks()), (COUNTS, Blocks(bk=16, bn=16)),
                           (COUNTS, Blocks(atomic=1)), ({"nav": 2}, Blocks())):
        cfg, m, inp, args = _setup(counts=counts)
        H, S, P = cfg.model.horizon, 3, 2
        ref_cache, cache = m.prefill(**args, reserve=H), m.prefill(**args, reserve=H)
        noise = {s: torch.randn_like(v) for s, v in inp["actions"].items()}
        prefix = {s: torch.randn_like(v) for s, v in noise.items()}
        ref = euler_sample(lambda x, sg, m=m, c=ref_cache: m.action_step(c, x, sg), noise, S,
                           prefix=prefix, prefix_len=P)
        sig = [float(v) for v in inference_sigmas(S, cfg.train.sigma_k)]
        B = sum(counts.values())
        sigma = torch.tensor(sig[:-1])[:, None, None].expand(S, B, H).clone()
        sigma[:, :, :P] = 0.0
        dt = torch.tensor([b - a for a, b in zip(sig[:-1], sig[1:], strict=True)],
                          dtype=torch.float32)
        step = FusedActionStep(m, blocks)

        def run(p, step=step, noise=noise, prefix=prefix, sigma=sigma, dt=dt, cache=cache):
            x = {s: v.clone() for s, v in noise.items()}
            for s in x:
                x[s][:, :p] = prefix[s][:, :p]
            return step.integrate(cache, x, sigma, dt, prefix=prefix, P=p)

        out = run(P)
        for s in ref:
            err = float((out[s] - ref[s]).abs().max())
            assert err < 5e-5, f"{counts} {blocks} {s}: integrate vs eager max |diff| {err}"
            assert torch.equal(out[s][:, :P], prefix[s][:, :P]), f"{s}: prefix not imposed"
        wrong = run(P - 1)  # the row at P-1 is then integrated, not committed
        assert max(float((wrong[s] - ref[s]).abs().max()) for s in ref) > 1e-3
    x = {s: v.clone() for s, v in noise.items()}
    for bad, what in (({s: v[:, :-1] for s, v in x.items()}, "contiguous fp32"),
                      ({s: v.double() for s, v in x.items()}, "contiguous fp32"),
                      ({"manip": x["nav"]}, "streams")):
        try:
            step.integrate(cache, bad, sigma, dt)
        except ValueError as e:
            assert what in str(e), e
        else:
            raise AssertionError(f"integrate accepted bad actions ({what})")
    try:
        step.integrate(cache, x, sigma, dt[:-1])
    except ValueError as e:
        assert "dt" in str(e), e
    else:
        raise AssertionError("integrate accepted a dt of the wrong length")


@torch.no_grad()
def check_sampler() -> None:
    """The ``fused+cudagraph`` sampler's own loop, less the CUDA graph and inductor (eager
    encoder / prefill in their place): with ``Blocks(io_kernel=1)`` it runs ``integrate``,
    with 0 a fused step a call and the update between; both equal the eager sampler, with a
    committed prefix of 2 and prefix actions given only for those 2 rows."""
    import dataclasses

    from uniwam_policy.inference import ActionSampler
    from uniwam_policy.tokenizer import build_tokenizer

    cfg, m, inp, args = _setup()
    tok = build_tokenizer(cfg.tokenizer).eval()
    g = torch.Generator().manual_seed(5)
    B, P = sum(COUNTS.values()), 2
    frame = torch.rand(B, 3, *cfg.tokenizer.canvas_hw, generator=g) * 2 - 1
    noise = {s: torch.randn(v.shape, generator=g) for s, v in inp["actions"].items()}
    prefix = {s: torch.randn(v.shape[0], P, v.shape[2], generator=g) for s, v in noise.items()}
    call = (COUNTS, frame, inp["text_ids"], inp["text_mask"], inp["state"], inp["state_valid"],
            noise, prefix, P)
    ref = ActionSampler(m, tok, 3)(*call)
    sampler = ActionSampler(m, tok, 3, mode="fused+cudagraph")
    sampler._encode, sampler._prefill = tok.encode_current, m.prefill  # eager: no inductor
    sampler._update = lambda x, v, dt: {s: x[s] + dt * v[s].float() for s in x}
    for io in (1, 0):
        sampler._step = FusedActionStep(m, dataclasses.replace(Blocks(), io_kernel=io))
        assert sampler._integrates() == bool(io)
        out = sampler._run(*call)
        for s in ref:
            err = float((out[s] - ref[s]).abs().max())
            assert err < 5e-5, f"io_kernel={io} {s}: fused sampler vs eager max |diff| {err}"
            assert torch.equal(out[s][:, :P], prefix[s].float()), f"{s}: prefix not kept"


@torch.no_grad()
def check_time_terms() -> None:
    """Steps given their time terms from one batched pass (``time_terms``, as the sampler
    runs them) equal steps that make their own, step by step, with a committed prefix (sigma
    0) in each; and a step refuses terms made for another row count."""
    cfg, m, inp, args = _setup(ONE)
    H = cfg.model.horizon
    cache = m.prefill(**args, reserve=H)
    step = FusedActionStep(m, compile_io=True)
    B = sum(COUNTS.values())
    sigmas = torch.tensor([0.9, 0.5, 0.2])[:, None, None].expand(3, B, H).clone()
    sigmas[:, :, :2] = 0.0
    terms = step.time_terms(sigmas, cache.counts)
    for i in range(3):
        x = {s: torch.randn_like(v) for s, v in inp["actions"].items()}
        a = step(cache, x, sigmas[i])
        b = step(cache, x, sigmas[i], time=terms[i])
        for s in a:
            err = float((a[s] - b[s]).abs().max())
            assert err < 1e-5, f"step {i} {s}: batched time terms max |diff| {err}"
    try:
        step(cache, x, sigmas[0], time=step.time_terms(sigmas[:, :1], cache.counts)[0])
    except ValueError as e:
        assert "time terms" in str(e), e
    else:
        raise AssertionError("time terms of another row count were accepted")


@torch.no_grad()
def check_split_fold() -> None:
    """The deterministic split-K: a residual GEMM in several splits leaves x as it was and
    stores one gated partial a split; the LayerNorm after adds them into x in split order (the
    float64 sum to fp32 rounding; a NaN part stays NaN) and normalizes the summed row; a
    LayerNorm told of no GEMM since adds nothing."""
    cfg, m, inp, args = _setup(ONE)
    step = FusedActionStep(m, Blocks(bk=16, bn=16))
    D, A = cfg.model.action_dim, cfg.model.heads * cfg.model.head_dim
    M = 24
    g = torch.Generator().manual_seed(7)
    lin = torch.nn.Linear(A, D)
    lin.weight.copy_(torch.randn(D, A, generator=g) * 0.2)
    lin.bias.copy_(torch.randn(D, generator=g))
    lin.weight[5, 0] = float("nan")  # column 5: split 0's part is NaN
    a = torch.randn(M, A, generator=g)
    x0 = torch.randn(M, D, generator=g) * 3
    plan = step._plan(M)["o"]
    assert plan.split >= 3, plan  # several partials per element
    ws = step._workspace(M, torch.float32, a.device)
    x = x0.clone()
    mod, modp = torch.zeros(M, 6 * D), torch.zeros(6, D)
    mod[:, 2 * D:3 * D] = torch.rand(M, D, generator=g) + 0.5  # the gate (column block 2)
    step._residual(a, lin, x, mod, modp, ws, 2, plan)
    assert torch.equal(x, x0), "a split GEMM wrote x before the next reader added its partials"
    ln = torch.nn.LayerNorm(D, elementwise_affine=False)
    h = torch.empty(M, D)
    step._ln(x, mod, modp, ln, h, -1, -1, ws, plan)
    gate = mod[:, 2 * D:3 * D].double()
    want = x0.double() + gate * (a.double() @ lin.weight.double().t() + lin.bias.double())
    ok = torch.ones(D, dtype=torch.bool)
    ok[5] = False
    err = float((x[:, ok].double() - want[:, ok]).abs().max())
    assert err < 1e-5 * float(want[:, ok].abs().max()), f"summed partials off by {err}"
    assert bool(x[:, 5].isnan().all()), "a NaN partial was lost"
    assert bool(h.isnan().all()), "the LayerNorm of a NaN row is not NaN"
    x[:, 5] = 0.0
    before = x.clone()
    step._ln(x, mod, modp, ln, h, -1, -1, ws, None)  # no GEMM since: the partials stay out
    assert torch.equal(x, before)
    assert torch.allclose(h, torch.nn.functional.layer_norm(x, (D,)), atol=1e-5)


@torch.no_grad()
def check_errors() -> None:
    cfg, m, inp, args = _setup()
    cache = m.prefill(**args)  # no action slots reserved
    sig = torch.full((3, cfg.model.horizon), 0.5)
    try:
        FusedActionStep(m)(cache, inp["actions"], sig)
    except ValueError as e:
        assert "reserve" in str(e), e
    else:
        raise AssertionError("a cache without action slots was accepted")
    for bad in ({"arch": "unified"}, {"arch": "concat"}):
        _, mb, _, _ = _setup(bad)
        try:
            FusedActionStep(mb)
        except ValueError as e:
            assert bad["arch"] in str(e) and "mixed" in str(e), e
        else:
            raise AssertionError(f"arch {bad['arch']} was accepted")
    try:
        Blocks(bk=48)
    except ValueError as e:
        assert "bk" in str(e) and "48" in str(e), e
    else:
        raise AssertionError("Blocks(bk=48) was accepted")


@torch.no_grad()
def check_prefill_gemm_benchmark() -> None:
    """benchmarks/prefill_gemm.py launches the fused step's GEMM kernel by hand: on every tile
    configuration it offers, its call equals F.linear (so the call follows the kernel's
    signature; a stale call once broke it unnoticed, since it runs only on a GPU)."""
    import importlib.util

    import torch.nn.functional as F

    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "benchmarks",
                        "prefill_gemm.py")
    spec = importlib.util.spec_from_file_location("prefill_gemm", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    g = torch.Generator().manual_seed(0)
    a, w, b = (torch.randn(*s, generator=g) for s in ((40, 96), (72, 96), (72,)))
    out = torch.empty(40, 72)
    for cfg in mod._configs():
        mod._triton_linear(a, w, b, out, cfg, pdl=False)
        err = float((out - F.linear(a, w, b)).abs().max())
        assert err < 1e-4, f"tiles {cfg}: max |diff| {err}"


@torch.no_grad()
def check_prefill_split() -> None:
    """The two-stream prefill with each expert's head split / q-k RMSNorm / K-V write as the
    Triton kernel (its CUDA default) returns the model's prefill cache: with q/k norm, without
    it, and at a head dim that is no power of two (masked head-dim lanes)."""
    from uniwam_policy.prefill import TwoStreamPrefill

    for over in (None, {**ONE, "qk_norm": False}, {**ONE, "head_dim": 24}):
        cfg, m, inp, args = _setup(over)
        with torch.no_grad():  # q/k norm weights away from one, so a dropped norm fails
            for layer in m.layers:
                for ex in (layer.video, layer.action):
                    for norm in (ex.q_norm, ex.k_norm):
                        if hasattr(norm, "weight"):
                            norm.weight.normal_(1.0, 0.3)
        R, packed = cfg.model.horizon, m.pack_context_kv()
        ref = m.prefill(**args, reserve=R, ctx_kv=packed)
        got = TwoStreamPrefill(m, compile=False, split_kernel=True)(**args, reserve=R,
                                                                    ctx_kv=packed)
        for name in ("k", "v"):
            for i, (a, b) in enumerate(zip(getattr(ref, name), getattr(got, name), strict=True)):
                err = float((a - b).abs().max())
                assert err < 1e-5, f"{over}: {name}[{i}] max |diff| {err}"


# The tile and option variants check one layer's kernels: the tiny preset's three layers would
# triple their time under the interpreter and add nothing (the defaults, the Euler loop and the
# per-layer wait still run all three)
ONE = {"layers": 1}

CASES = {
    "default": lambda: check_step(None, None, packed=True),
    "one_split": lambda: check_step(ONE, Blocks(target_ctas=1, bn=32, bk=32)),
    # 24 token rows in two 16-row tiles, key blocks of 16: partial tiles everywhere
    "row_tiles": lambda: check_step(ONE, Blocks(bm=16, bn=16, bk=32, bkv=16)),
    "atomic": lambda: check_step(None, Blocks(atomic=1), repeatable=False),
    # small K pieces: every residual GEMM in several atomic splits
    "atomic_splits": lambda: check_step(ONE, Blocks(atomic=1, bk=16, bn=16), repeatable=False),
    # every residual GEMM in several splits, their partials added by the next LayerNorm and
    # the step's end: repeatable
    "fold_splits": lambda: check_step(ONE, Blocks(bk=16, bn=16)),
    "split_fold": check_split_fold,
    # a head dim that is no power of two (as the small preset's 48): QKV tiles wider than a
    # head, cross-q tiles that do not nest with heads
    # operands loaded before the PDL wait: context key blocks (several, in blocks of 16, for
    # the self-attention; all for the cross-attention), the GEMM epilogues' bias / gate /
    # norm weights, the LayerNorms' affine weights and modulation (ln_pre), with atomic and with
    # deterministic split-K, and without qk norm or gate
    "preload": lambda: check_step(ONE, Blocks(kv_preload=2, pre_epi=1, bk=16, bn=16, bkv=16,
                                               target_ctas=12, atomic=1), repeatable=False),
    "preload_det": lambda: check_step(ONE, Blocks(kv_preload=1, pre_epi=1, ln_pre=1)),
    "preload_plain": lambda: check_step({**ONE, "causal_actions": False, "action_cross_attn": False,
                                         "qk_norm": False}, Blocks(kv_preload=2, pre_epi=1,
                                                                   bkv=16, ln_pre=1)),
    # per-GEMM tiles: QKV row tiles of 16 (24 rows: two, one partial), cross-q / FFN-up
    # columns of 16 while the residual GEMMs keep 32
    "gemm_tiles": lambda: check_step(ONE, Blocks(qkv_bm=16, wide_bn=16)),
    # nothing before the PDL wait, every GEMM on the one column tile, the first defaults
    "no_preload": lambda: check_step(ONE, Blocks(kv_preload=0, pre_epi=0, ln_pre=0, wide_bn=0,
                                                  attn_stages=2, attn_warps=4, ln_warps=4)),
    "hd24": lambda: check_step({**ONE, "head_dim": 24}, None),
    "plain": lambda: check_step({**ONE, "causal_actions": False, "action_cross_attn": False,
                                 "qk_norm": False}, None),
    # attention programs of 16 query rows: a horizon of 40 gives 3 blocks of them (the last
    # partial); the causal self-attention's first block skips the key block past its last
    # query (keys 64-77: 38 context keys, then the actions), the cross-attention reads all
    "attn_q_blocks": lambda: check_step({**ONE, "horizon": 40}, Blocks(attn_bq=16, bkv=16)),
    "wait_layer": check_wait_layer,
    "prefill_gemm": check_prefill_gemm_benchmark,
    "prefill_split": check_prefill_split,
    "euler": check_euler,
    "integrate": check_integrate,
    "sampler": check_sampler,
    "time_terms": check_time_terms,
    "errors": check_errors,
}

if __name__ == "__main__":
    if os.environ.get("TRITON_INTERPRET") != "1":
        raise SystemExit("run with TRITON_INTERPRET=1 (Triton's CPU interpreter)")
    for name in sys.argv[1:] or CASES:
        CASES[name]()
        print(f"ok {name}", flush=True)
