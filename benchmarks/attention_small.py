"""The paper preset's attention calls, alone, under each attention backend (GPU only).

In one paper-preset sampler call, 687 cuDNN attention kernels take 6.6 ms on an H200, about
9.6 us each, although each attends at most 160 keys (``benchmarks/results/latency_trials_H200.json``).
This times the three shapes of one call, per backend, with every attention replayed 200 times in
one CUDA graph (so launch overhead from the host is gone, as in the sampler's graph):

- ``step_joint``: 2 rows x 24 heads, 32 action queries over 128 cached context keys + the 32 action
  keys; the mask (all context, causal over actions) is causal aligned to the lower right;
- ``step_cross``: the same queries over the 33 text + state keys, with key padding;
- ``prefill``: 128 context queries over themselves, with the prefill's layout mask.

    python benchmarks/attention_small.py [--out results/attention_small_<card>.json]

Measured on an H200 (2026-12-21, under ``attention_small`` in
``benchmarks/results/latency_trials_H200.json``): alone, the written-out attention (two GEMMs
around a fused fp32 softmax) takes 8.8-10.4 us a call against 14.6-15.1 us for SDPA. That does not
carry over: with the model's attention written out the same way, the whole sampler call got 7.6 %
slower (38.70 against 35.96 ms), and the code path was removed. In the compiled graph an SDPA call
costs its 9.6 us kernel alone; here it is timed with the work around it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch
import torch.nn.functional as F
from torch.nn.attention import SDPBackend, sdpa_kernel

B, HEADS, HD = 2, 24, 128
N_CTX, N_ACT, N_TXT = 128, 32, 33


def _shapes(dev):
    g = torch.Generator(device="cpu").manual_seed(0)

    def r(n):
        return torch.randn(B, HEADS, n, HD, generator=g).to(dev, torch.bfloat16)

    own = torch.ones(N_ACT, N_ACT, dtype=torch.bool).tril()
    joint = torch.cat([torch.ones(N_ACT, N_CTX, dtype=torch.bool), own], 1).to(dev)
    pad = torch.ones(B, 1, 1, N_TXT, dtype=torch.bool)
    pad[0, ..., 6:-1] = False  # row 0: a 6-token instruction + the state token
    pre = torch.ones(N_CTX, N_CTX, dtype=torch.bool)
    pre[:120, 120:] = False  # V_t reads V_t only; the learnable tokens read V_t and one another
    return {
        "step_joint": (r(N_ACT), r(N_CTX + N_ACT), r(N_CTX + N_ACT), joint),
        "step_cross": (r(N_ACT), r(N_TXT), r(N_TXT), pad.to(dev)),
        "prefill": (r(N_CTX), r(N_CTX), r(N_CTX), pre.to(dev)),
    }


def _math(q, k, v, mask):
    s = (q @ k.transpose(-1, -2)).float() * HD**-0.5
    return (s.masked_fill(~mask, float("-inf")).softmax(-1).to(q.dtype)) @ v


def _variants(name, mask):
    from torch.nn.attention.bias import causal_lower_right

    def backend(b, m=None):
        def fn(q, k, v):
            with sdpa_kernel([b]):
                return F.scaled_dot_product_attention(q, k, v, attn_mask=mask if m is None else m)
        return fn

    out = {"sdpa_default": lambda q, k, v: F.scaled_dot_product_attention(q, k, v, attn_mask=mask),
           "cudnn": backend(SDPBackend.CUDNN_ATTENTION),
           "efficient": backend(SDPBackend.EFFICIENT_ATTENTION),
           "math_compiled": torch.compile(lambda q, k, v: _math(q, k, v, mask), dynamic=False)}
    if name == "step_joint":  # the same mask as a lower-right causal bias: flash can take it
        bias = causal_lower_right(N_ACT, N_CTX + N_ACT)
        out["flash_causal_lower_right"] = backend(SDPBackend.FLASH_ATTENTION, bias)
        out["efficient_causal_lower_right"] = backend(SDPBackend.EFFICIENT_ATTENTION, bias)
    return out


def _time_us(fn, q, k, v, reps=200, rounds=5):
    ref = fn(q, k, v)  # warm up (compilation, workspace)
    torch.cuda.synchronize()
    g = torch.cuda.CUDAGraph()
    s = torch.cuda.Stream()
    s.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(s):
        fn(q, k, v)
    torch.cuda.current_stream().wait_stream(s)
    with torch.cuda.graph(g):
        for _ in range(reps):
            fn(q, k, v)
    per = []
    for _ in range(rounds):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        g.replay()
        b.record()
        torch.cuda.synchronize()
        per.append(a.elapsed_time(b) * 1e3 / reps)
    return sorted(per)[len(per) // 2], ref


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if not torch.cuda.is_available():
        raise SystemExit("attention_small.py times CUDA kernels; no CUDA device here")
    dev = torch.device("cuda")
    card = torch.cuda.get_device_name(dev)
    res = {"device": card, "torch": torch.__version__,
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "shapes": {"rows": B, "heads": HEADS, "head_dim": HD, "context": N_CTX,
                      "actions": N_ACT, "text_plus_state": N_TXT}, "us_per_call": {}}
    for name, (q, k, v, mask) in _shapes(dev).items():
        ref = _math(q, k, v, mask).float()
        row = {}
        for var, fn in _variants(name, mask).items():
            try:
                us, out = _time_us(fn, q, k, v)
                row[var] = {"us": round(us, 2),
                            "max_abs_diff_vs_math": float((out.float() - ref).abs().max())}
            except Exception as e:  # a backend that refuses the shape: say which and why
                row[var] = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
            print(f"{name:>11} {var:>28}: {row[var]}", flush=True)
        res["us_per_call"][name] = row
    path = a.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                 "attention_small_" + "".join(c if c.isalnum() else "_"
                                                              for c in card).strip("_") + ".json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
