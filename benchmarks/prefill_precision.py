"""How far each prefill path's K/V cache lies from the fp32 prefill of the same weights.

    python benchmarks/prefill_precision.py --preset paper-noax --out $OUT/prefill_precision.json

It compares, layer by layer, the caches of the model's eager prefill and of the two-stream
prefill (``policy/prefill.py``) with and without inductor and its Triton head-split kernel,
each against the fp32 prefill, and runs each path twice to see whether it repeats itself bit
for bit (the two-stream prefill writes on two CUDA streams). GPU, random weights, the latency
benchmark's inputs; outside a CUDA graph.

Why: ``inference.py --fp32-ref`` showed the fused sampler's ``paper-noax`` call 4.2e-3 from the
fp32 call against 7.4e-4 for the eager bf16 call. Here (H100, 2026-12-22) every two-stream path
was nearer the fp32 cache than the eager prefill (largest K difference 0.061 against 0.079) and
repeated itself, which moved the search to the sampler's CUDA graph: there the side stream's
query writes raced the main stream's queued reads of a reused block (fixed in the prefill).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
from uniwam_policy.prefill import TwoStreamPrefill  # noqa: E402


def _diffs(cache, ref) -> dict:
    """Largest |K - K_ref| and |V - V_ref| over the context slots, per layer."""
    n = ref.k[0].shape[2]
    return {name: [round(float((a[:, :, :n].float() - b[:, :, :n].float()).abs().max()), 6)
                   for a, b in zip(getattr(cache, name), getattr(ref, name), strict=True)]
            for name in ("k", "v")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper-noax")
    p.add_argument("--device", default="cuda",
                   help="cuda; cpu only to try the script (tiny preset, TRITON_INTERPRET=1)")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("benchmarks/prefill_precision.py needs a CUDA GPU")
    torch.set_grad_enabled(False)
    dev = torch.device(a.device)
    cfg, model, tok, counts, frame, ids, tmask, state, sv, noise = bench.latency_setup(
        a.preset, dev, torch.bfloat16)
    lat = tok.encode_current(frame)
    R = model.action_tokens(cfg.model.horizon)
    args = (counts, lat, ids, tmask, state, sv)
    m32 = copy.deepcopy(model).float()
    ref = m32.prefill(counts, lat.float(), ids, tmask, state.float(), sv, ctx_kv=None)
    del m32
    if dev.type == "cuda":
        torch.cuda.empty_cache()
    packed = model.pack_context_kv()
    paths = {
        "eager model.prefill": model.prefill,  # the same signature as TwoStreamPrefill
        "two-stream, compiled, split kernel (the sampler's)": TwoStreamPrefill(model),
        "two-stream, compiled, no split kernel": TwoStreamPrefill(model, split_kernel=False),
        "two-stream, eager, split kernel": TwoStreamPrefill(model, compile=False,
                                                            split_kernel=True),
        "two-stream, eager, no split kernel": TwoStreamPrefill(model, compile=False,
                                                               split_kernel=False),
    }
    res = {"device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
           "torch": torch.__version__,
           "preset": a.preset, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "what": "per layer, max |K - K_fp32| and |V - V_fp32| over the context slots",
           "paths": {}}
    for name, fn in paths.items():
        c1, c2 = (fn(*args, reserve=R, ctx_kv=packed) for _ in range(2))
        same = all(torch.equal(x, y) for x, y in zip(c1.k + c1.v, c2.k + c2.v, strict=True))
        d = _diffs(c1, ref)
        row = {"repeats_bitwise": same, "max_k": max(d["k"]), "max_v": max(d["v"]), **d}
        res["paths"][name] = row
        print(f"{name}: max |dK| {row['max_k']:.4g}, max |dV| {row['max_v']:.4g}, repeats "
              f"bitwise {same}; per-layer K {d['k'][:4]} ... {d['k'][-3:]}", flush=True)
    path = bench.card_path(a.out, "prefill_precision", res["device"])
    bench.write_json(path, res)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
