"""Checks of ``uniwam_policy.fused`` run under Triton's CPU interpreter.

``TRITON_INTERPRET=1`` must be set before triton decorates the kernels, so ``test_fused.py``
runs this file in a subprocess: ``python _fused_interp.py CASE``. Exits non-zero on failure."""

from __future__ import annotations

import os
import sys

import torch
import triton
import triton.language as tl

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _inputs import model_inputs  # noqa: E402
from uniwam_policy import fused  # noqa: E402
from uniwam_policy.config import get_preset  # noqa: E402
from uniwam_policy.flow import euler_sample  # noqa: E402
from uniwam_policy.fused import Blocks, FusedActionStep  # noqa: E402
from uniwam_policy.model import UniWAM  # noqa: E402

COUNTS = {"manip": 2, "nav": 1}


def _setup(model_over: dict | None = None, seed: int = 0):
    cfg = get_preset("tiny")
    if model_over:
        cfg = cfg.replace(model=model_over)
    torch.manual_seed(seed)
    m = UniWAM(cfg).eval()
    with torch.no_grad():  # O(1) velocities, so an absolute tolerance means something
        for head in m.action_head.values():
            head.weight.normal_(0.0, 0.3)
        for name, p in m.layers.named_parameters():  # the model starts them at zero
            if ".action." in f".{name}" and name.endswith("bias"):
                p.normal_(0.0, 0.2)
    inp = model_inputs(cfg, COUNTS, seed=3)
    inp["text_mask"][0, 5:] = False  # a padded instruction: the cross-attention key mask
    inp["text_mask"][2, 1:] = False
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
def check_wait_layer(blocks: Blocks | None = None) -> None:
    """The step reads no layer's self-attention K/V before ``wait_layer(i)``, and nothing of
    the cache before ``wait_layer(0)`` (which also stands for the context mask and all layers'
    cross-attention K/V, made before the prefill's layers): it runs on a cache of garbage that
    the hook fills in layer by layer, as the overlapped prefill does on its stream, and still
    equals the step on the whole cache."""
    cfg, m, inp, args = _setup()
    H = cfg.model.horizon
    sig = torch.full((3, H), 0.6)
    true = m.prefill(**args, reserve=H)
    ref = FusedActionStep(m, blocks)(m.prefill(**args, reserve=H), inp["actions"], sig)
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
    out = FusedActionStep(m, blocks)(cache, inp["actions"], sig, wait_layer=fill)
    assert order == list(range(len(m.layers))), order
    for s in ref:
        err = float((out[s] - ref[s]).abs().max())
        assert err < 2e-5, f"{s}: filled-in-layer-by-layer vs whole cache max |diff| {err}"
    # and the check can fail: a hook that fills layer i one layer late changes the result
    scramble()
    late = FusedActionStep(m, blocks)(cache, inp["actions"], sig,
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
    try:
        FusedActionStep(m, Blocks(prefetch=2, fold_cross=1))
    except ValueError as e:
        assert "fold_cross" in str(e) and "prefetch=2" in str(e), e
    else:
        raise AssertionError("fold_cross with the next-GEMM prefetch was accepted")
    try:
        FusedActionStep(m, Blocks(prefetch=1))
    except ValueError as e:
        assert "prefetch" in str(e) and "interpreter" in str(e), e
    else:
        raise AssertionError("an L2 prefetch (inline PTX) was accepted on the interpreter")


@triton.jit
def _probe_weight_lines(off_ptr, live_ptr, rows0, row_hi, K, k_lo, k_hi, R: tl.constexpr,
                        EPL: tl.constexpr, LINES: tl.constexpr):
    rows = rows0 + tl.arange(0, R)
    offs, live = fused._weight_lines(rows, rows < row_hi, K, k_lo, k_hi, EPL, LINES)
    i = tl.arange(0, R)[:, None] * LINES + tl.arange(0, LINES)[None, :]
    tl.store(off_ptr + i, offs)
    tl.store(live_ptr + i, live.to(tl.int8))


@triton.jit
def _probe_kv_lines(off_ptr, live_ptr, head, Nk, skn, HD: tl.constexpr, EPL: tl.constexpr,
                    KEYS: tl.constexpr, LPK: tl.constexpr):
    offs, live = fused._kv_lines(head, Nk, skn, HD, EPL, KEYS, LPK)
    i = tl.arange(0, KEYS)[:, None] * LPK + tl.arange(0, LPK)[None, :]
    tl.store(off_ptr + i, offs)
    tl.store(live_ptr + i, live.to(tl.int8))


def _lines_cover(offs, live, epl: int, want: set[int], what: str) -> None:
    """The live lines (EPL elements from each offset) hold every wanted element and start on
    wanted elements only (no line of another program's slice)."""
    starts = offs[live.bool()].tolist()
    stray = [o for o in starts if o not in want]
    assert not stray, f"{what}: lines start outside the slice at {stray[:4]}"
    got = {o + j for o in starts for j in range(epl)} & want
    assert got == want, f"{what}: {len(want - got)} of {len(want)} elements not prefetched"


@torch.no_grad()
def check_own_lines() -> None:
    """Prefetch 3's addresses (a GPU-only option: the prefetch itself is inline PTX): for every
    program of every GEMM of the tiny preset's step, the lines it prefetches are exactly its
    weight slice; for an attention program, exactly its head's keys / values."""
    cfg, m, inp, args = _setup()
    step = FusedActionStep(m)
    step.blocks = Blocks(prefetch=3, bn=16, bk=16)  # launch sizes only: no kernel runs with it
    M = sum(COUNTS.values()) * m.action_tokens(cfg.model.horizon)
    plan = step._plan(M)
    ex, hd = m.layers[0].action, cfg.model.head_dim
    for name, lin in (("qkv", ex.qkv), ("cq", ex.cq), ("up", ex.ffn[0]), ("o", ex.o),
                      ("co", ex.co), ("down", ex.ffn[2])):
        s, w = plan[name], lin.weight
        N, K = w.shape
        own = step._own(w, s)
        epl, lines = own["EPL"], own["PF_LINES"]
        R = fused._pow2(hd) if name == "qkv" else step.blocks.bn
        for t in range(s.n_tiles):
            rows0, row_hi = (t * hd, (t + 1) * hd) if name == "qkv" else (t * R, N)
            for sp in range(s.split):
                k_lo, k_hi = sp * s.k_split, min((sp + 1) * s.k_split, K)
                offs = torch.empty(R * lines, dtype=torch.int64)
                live = torch.empty(R * lines, dtype=torch.int8)
                _probe_weight_lines[(1,)](offs, live, rows0, row_hi, K, k_lo,
                                          (sp + 1) * s.k_split, R=R, EPL=epl, LINES=lines)
                want = {r * K + k for r in range(rows0, min(rows0 + R, row_hi, N))
                        for k in range(k_lo, k_hi)}
                _lines_cover(offs, live, epl, want, f"{name} tile {t} split {sp}")
    cache = m.prefill(**args, reserve=m.action_tokens(cfg.model.horizon))
    kc = cache.k[0]
    B, heads, Nk, HD = kc.shape
    own = step._own_kv(step._attn_args(kc, cache.v[0], None, 1, Nk))
    keys, lpk, epl = own["PF_KEYS"], own["PF_LPK"], own["EPL"]
    for b in range(B):
        for h in range(heads):
            head = b * kc.stride(0) + h * kc.stride(1)
            offs = torch.empty(keys * lpk, dtype=torch.int64)
            live = torch.empty(keys * lpk, dtype=torch.int8)
            _probe_kv_lines[(1,)](offs, live, head, Nk, kc.stride(2), HD=HD, EPL=epl,
                                  KEYS=keys, LPK=lpk)
            want = {head + n * kc.stride(2) + d for n in range(Nk) for d in range(HD)}
            _lines_cover(offs, live, epl, want, f"keys of row {b} head {h}")


CASES = {
    "default": lambda: check_step(None, None, packed=True),
    "one_split": lambda: check_step(None, Blocks(target_ctas=1, bn=32, bk=32)),
    # 24 token rows in two 16-row tiles, key blocks of 16: partial tiles everywhere
    "row_tiles": lambda: check_step(None, Blocks(bm=16, bn=16, bk=32, bkv=16)),
    "atomic": lambda: check_step(None, Blocks(atomic=1), repeatable=False),
    # every GEMM split-K (QKV, cross-q and FFN-up too), small K pieces: several splits each
    "split_all": lambda: check_step(None, Blocks(split_all=1, bk=16, bn=16)),
    # a head dim that is no power of two (as the small preset's 48): QKV tiles wider than a
    # head (self-attention fused), cross-q tiles that do not nest with heads (cross not fused)
    "hd24": lambda: check_step({"head_dim": 24}, None),
    "hd24_split_fuse": lambda: check_step({"head_dim": 24},
                                          Blocks(split_all=1, fuse_attn=1, bk=16, bn=16)),
    "plain": lambda: check_step({"causal_actions": False, "action_cross_attn": False,
                                 "qk_norm": False}, None),
    # attention in the GEMM tails: one tile a head, two tiles a head with split-K everywhere,
    # two heads a tile
    "fuse_attn": lambda: check_step(None, Blocks(fuse_attn=1), packed=True),
    "fuse_attn_tiles": lambda: check_step(None, Blocks(fuse_attn=1, split_all=1, bn=16, bk=16)),
    "fuse_attn_wide": lambda: check_step(None, Blocks(fuse_attn=1, bn=64)),
    "own_lines": check_own_lines,
    "wait_layer": check_wait_layer,
    "wait_layer_fold": lambda: check_wait_layer(Blocks(fold_cross=1, atomic=1)),
    # the cross-attention folded into the context (one kernel, atomics): default and partial
    # tiles, a padded instruction (the key mask) in both
    "fold_cross": lambda: check_step(None, Blocks(fold_cross=1), repeatable=False, packed=True),
    "fold_cross_tiles": lambda: check_step(None, Blocks(fold_cross=1, bm=16, bn=16, bk=32),
                                           repeatable=False),
    "euler": check_euler,
    "errors": check_errors,
}

if __name__ == "__main__":
    if os.environ.get("TRITON_INTERPRET") != "1":
        raise SystemExit("run with TRITON_INTERPRET=1 (Triton's CPU interpreter)")
    for name in sys.argv[1:] or CASES:
        CASES[name]()
        print(f"ok {name}", flush=True)
