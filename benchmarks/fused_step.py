"""One Euler action step of the paper preset: the fused Triton step (``policy/fused.py``) against
the model's own step, each replayed as a CUDA graph, over a list of tile configurations.

    python benchmarks/fused_step.py --out benchmarks/results/fused_step_<card>.json
    python benchmarks/fused_step.py --blocks "" --blocks bn=32 --blocks bm=32,num_stages=3

For each ``--blocks`` spec (``NAME=INT,...`` over ``fused.Blocks``; "" is the default) it prints
and records the median step time, the largest difference to the eager step, and with
``--profile`` the kernel-time table of one replay. ``--compiled`` also times the step that the
``compilefull+cudagraph`` mode runs (torch.compile of ``UniWAM.action_step``, about a minute to
compile). ``--prefill compiled`` (``packed``, ``streams``, ``autotune``) also times and profiles
the static-KV prefill compiled whole, with per-layer context K/V projections (with them packed
into one GEMM as the compiled sampler modes run it; that with the action expert on a second
stream, ``policy/prefill.py``; packed plus inductor's GEMM autotuning), and checks its K/V
against the eager prefill's. GPU only:
bf16, random weights, 1 manip + 1 nav row, H = 32.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
from uniwam_policy.fused import Blocks, FusedActionStep  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper", help="paper, paper-noax, small, ...")
    p.add_argument("--blocks", action="append", default=None, metavar="SPEC",
                   help='fused.Blocks fields, e.g. "bn=32,num_stages=3", plus pdl=1 for '
                        'programmatic dependent launch and io=0 for the step\'s input/output '
                        'work uncompiled (repeatable; "" = defaults)')
    p.add_argument("--iters", type=int, default=50)
    p.add_argument("--profile", action="store_true", help="kernel table of each spec's step")
    p.add_argument("--profile-top", type=int, default=16, metavar="N",
                   help="kernels listed in each --profile table (by time)")
    p.add_argument("--compiled", action="store_true", help="also time the compiled step")
    p.add_argument("--prefill", action="append", default=[],
                   choices=("compiled", "packed", "streams", "autotune"),
                   help="also time and profile the compiled static-KV prefill: with each layer's "
                        "context K/V projections (compiled), with all of them in one GEMM as the "
                        "sampler runs it (packed), that with the action expert on a second CUDA "
                        "stream (streams, policy/prefill.py), or packed with inductor's GEMM "
                        "autotuning (autotune); repeatable")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if not torch.cuda.is_available():
        raise SystemExit("benchmarks/fused_step.py needs a CUDA GPU")
    torch.set_grad_enabled(False)  # inference only (the graphs capture no autograd state)
    specs = a.blocks if a.blocks is not None else [""]
    # all parsed before the slow setup; "pdl=1" / "io=0" in a spec are the step's launch and
    # compile options, not tile sizes
    items = [[i.strip() for i in s.split(",")] for s in specs]
    pdls = ["pdl=1" in it for it in items]
    ios = ["io=0" not in it for it in items]
    options = ("pdl=0", "pdl=1", "io=0", "io=1")
    blocks = [Blocks.from_spec(",".join(i for i in it if i not in options)) for it in items]
    dev = torch.device("cuda")
    cfg, model, tok, counts, frame, ids, tmask, state, sv, x = bench.latency_setup(
        a.preset, dev, torch.bfloat16)  # the inputs benchmarks/inference.py times
    B, H = frame.shape[0], cfg.model.horizon
    sig = torch.full((B, H), 0.5, device=dev)
    with torch.no_grad():
        lat = tok.encode_current(frame)
        cache = model.prefill(counts, lat, ids, tmask, state, sv, reserve=model.action_tokens(H))
        ref = model.action_step(cache, x, sig)
    name = torch.cuda.get_device_name(dev)
    out = {"device": name, "torch": torch.__version__, "preset": a.preset, "rows": B,
           "horizon": H, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "what": "one action step (all action layers), CUDA-graph replay, median ms",
           "fused": []}
    path = bench.card_path(a.out, "fused_step", name)

    def dump():
        bench.write_json(path, out)

    def timed(step):
        with torch.no_grad():
            got = step(cache, x, sig)
            diff = bench.max_abs_diff(got, ref)
            return bench._graph_ms(lambda: step(cache, x, sig), a.iters, 5), diff

    for spec, bl, pdl, io in zip(specs, blocks, pdls, ios, strict=True):
        row = {"blocks": spec, "resolved": {**bl.__dict__, "pdl": pdl, "compile_io": io}}
        try:
            step = FusedActionStep(model, bl, pdl=pdl, compile_io=io)
            (med, best), diff = timed(step)
            row.update(median_ms=med, min_ms=best, max_abs_diff_vs_eager_step=diff)
            if a.profile:
                g_step, _ = bench.capture_graph(lambda step=step: step(cache, x, sig))
                row["profile_one_step"] = bench._profile(g_step.replay, top=a.profile_top)
        except Exception as e:  # report, don't hide
            row["error"] = f"{type(e).__name__}: {str(e)[:300]}"
        out["fused"].append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "profile_one_step"}), flush=True)
        dump()
    if a.compiled:
        t0 = time.perf_counter()
        step = torch.compile(model.action_step, dynamic=False)
        (med, best), diff = timed(step)
        out["compiled"] = {"median_ms": med, "min_ms": best, "max_abs_diff_vs_eager_step": diff,
                           "setup_s": time.perf_counter() - t0}
        print(json.dumps(out["compiled"]), flush=True)
    for kind in a.prefill:
        out.setdefault("prefill", {})[kind] = _prefill(model, counts, lat, ids, tmask, state,
                                                       sv, model.action_tokens(H), kind, a.iters,
                                                       cache)
        print(json.dumps({"prefill": kind, **{k: v for k, v in out["prefill"][kind].items()
                                               if k != "profile"}}), flush=True)
        dump()
    eager_med, _ = bench._graph_ms(lambda: model.action_step(cache, x, sig), a.iters, 5)
    out["eager_in_graph_ms"] = eager_med
    dump()
    print(f"wrote {path}")
    return 0


def _prefill(model, counts, lat, ids, tmask, state, sv, reserve, kind, iters, ref):
    """The static-KV prefill compiled with PDL (``compiled``: as one graph; ``packed``: with the
    context K/V of all layers in one GEMM, as the sampler's compiled CUDA-graph modes run it;
    ``streams``: that with the action expert on a second stream; ``autotune``: packed plus
    inductor's GEMM autotuning), replayed in a CUDA graph: median ms, compile seconds, the largest
    K/V difference to the eager prefill ``ref`` after a replay, and the kernel table of one."""
    opts = {"triton.enable_pdl": True}
    if kind == "autotune":
        opts.update(max_autotune_gemm=True, max_autotune_gemm_backends="ATEN,TRITON")
    ctx_kv = None if kind == "compiled" else model.pack_context_kv()
    t0 = time.perf_counter()
    try:
        if kind == "streams":
            from uniwam_policy.prefill import TwoStreamPrefill

            fn = TwoStreamPrefill(model, options=opts)
        else:
            fn = torch.compile(model.prefill, dynamic=False, options=opts)
        call = lambda: fn(counts, lat, ids, tmask, state, sv, reserve=reserve,  # noqa: E731
                          ctx_kv=ctx_kv)
        med, best = bench._graph_ms(call, iters, 3)
        g, got = bench.capture_graph(call)
        g.replay()
        torch.cuda.synchronize()
        n = ref.n_ctx  # the context slots (the steps timed before have written the action tail)
        diff = max(float((b[:, :, :n].float() - a[:, :, :n].float()).abs().max())
                   for a, b in zip(ref.k + ref.v, got.k + got.v, strict=True))
        return {"median_ms": med, "min_ms": best, "setup_s": time.perf_counter() - t0,
                "max_abs_diff_vs_eager_kv": diff, "profile": bench._profile(g.replay, top=24)}
    except Exception as e:  # report, don't hide
        return {"error": f"{type(e).__name__}: {str(e)[:300]}"}


if __name__ == "__main__":
    sys.exit(main())
