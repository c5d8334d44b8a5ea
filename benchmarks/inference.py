"""UniWAM inference / training throughput benchmark.

GPU (default):  python benchmarks/inference.py --device cuda
    paper preset, random weights, bf16, two streams packed (1 manip + 1 nav row, each
    120 current-frame video tokens + 4 learnable, H = 32) -> median latency of the whole
    observation-to-actions path (encode current frame, prefill video K/V, 10 Euler steps) for
    eager and optimised (CUDA graph; torch.compile reduce-overhead with --modes) execution, next
    to a floor computed from bytes (weights read once per pass) and FLOPs; small preset latency
    and training samples/s.
CPU:  python benchmarks/inference.py --device cpu --presets tiny,small   (fp32)

Results are printed and written to benchmarks/results/inference_<device-name>.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import time

import torch

try:
    import uniwam_policy  # noqa: F401
except ImportError:  # running from a checkout without the editable install
    import importlib.util

    _spec = importlib.util.spec_from_file_location(
        "uniwam_policy", os.path.join(os.path.dirname(os.path.abspath(__file__)), "..",
                                      "policy", "__init__.py"),
        submodule_search_locations=[os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "..", "policy")])
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules["uniwam_policy"] = _mod
    _spec.loader.exec_module(_mod)

from uniwam_policy.config import get_preset  # noqa: E402
from uniwam_policy.inference import ActionSampler, capture_graph  # noqa: E402
from uniwam_policy.model import STREAM_DIMS, UniWAM  # noqa: E402
from uniwam_policy.objective import training_losses  # noqa: E402
from uniwam_policy.tokenizer import build_tokenizer  # noqa: E402

# dense bf16 tensor-core peak and HBM bandwidth (vendor datasheets, SXM parts)
PEAKS = {"H200": (989e12, 4.8e12), "H100": (989e12, 3.35e12), "A100": (312e12, 2.0e12)}


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize()


def _median_ms(fn, dev, iters, warmup):
    for _ in range(warmup):
        fn()
    _sync(dev)
    ts = []
    for _ in range(iters):
        t = time.perf_counter()
        fn()
        _sync(dev)
        ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts), min(ts)


def _floor(model, cfg, B, steps, bytes_per, peaks):
    """Bytes: every weight used by a pass is read once. FLOPs: 2 * params * tokens + attention."""
    m = cfg.model
    H, n, ntok = m.horizon, m.n_learnable, cfg.tokens_per_latent
    vid = sum(p.numel() for layer in model.layers for p in layer.video.parameters())
    act_all = sum(p.numel() for layer in model.layers for p in layer.action.parameters())
    act_ctx = sum(p.numel() for layer in model.layers if layer.action.cross
                  for mod in (layer.action.ck, layer.action.cv) for p in mod.parameters())
    act_step = act_all - act_ctx  # cross-attn K/V of the text are cached in the prefill
    nv, na_pre = B * (ntok + n), B * n
    A = m.attn_dim
    Lc = m.text_len + 1
    # prefill: per layer linear FLOPs 2 * params * tokens; attention QK^T + PV 4 * A * Nq * Nk
    fl_pre = 2 * (vid * nv + act_all * na_pre)
    fl_pre += m.layers * 4 * A * (nv + na_pre) * (ntok + 2 * n) + m.layers * 4 * A * nv * Lc
    fl_step = 2 * act_step * B * H + m.layers * 4 * A * B * H * (ntok + 2 * n + H)
    fl_step += m.layers * 4 * A * B * H * Lc
    by_pre = (vid + act_all) * bytes_per
    by_step = act_step * bytes_per
    peak_f, peak_b = peaks
    t_pre = max(fl_pre / peak_f, by_pre / peak_b)
    t_step = max(fl_step / peak_f, by_step / peak_b)
    return {
        "flops_prefill": fl_pre, "flops_per_step": fl_step,
        "bytes_prefill": by_pre, "bytes_per_step": by_step,
        "floor_ms_bytes": (by_pre + steps * by_step) / peak_b * 1e3,
        "floor_ms_flops": (fl_pre + steps * fl_step) / peak_f * 1e3,
        "floor_ms": (t_pre + steps * t_step) * 1e3,
        "peak_flops": peak_f, "peak_bytes_per_s": peak_b,
    }


def _profile(fn, top=12):
    """GPU kernel time by kernel name over one eager call (ms), plus total kernel time."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CUDA]) as prof:
        fn()
        torch.cuda.synchronize()
    rows = []
    tot, n = 0.0, 0
    for ev in prof.key_averages():
        t = getattr(ev, "device_time_total", getattr(ev, "cuda_time_total", 0.0))
        if t <= 0 or ev.key.startswith(("ProfilerStep", "cuda")):
            continue
        rows.append((t / 1e3, ev.count, ev.key[:90]))
    rows.sort(reverse=True)
    kernels = [r for r in rows if not r[2].startswith("aten::")]
    tot = sum(r[0] for r in kernels)
    n = sum(r[1] for r in kernels)
    return {"kernel_ms_total": tot, "kernel_launches": n,
            "top": [{"ms": round(t, 3), "count": c, "name": k} for t, c, k in kernels[:top]]}


def _preset(name):
    """``paper`` etc., or ``paper-noax``: the preset without text/state cross-attention in the
    action expert (actions then read text and state only through V_t in the joint attention)."""
    base, _, var = name.partition("-")
    cfg = get_preset(base)
    if var == "noax":
        cfg = cfg.replace(model={"action_cross_attn": False})
    elif var:
        raise ValueError(f"unknown preset variant {name!r}")
    return cfg


def _graph_ms(fn, iters, warmup):
    """Median / min ms of replaying one CUDA graph of ``fn`` (warmed up on a side stream)."""
    g, _ = capture_graph(fn)
    return _median_ms(g.replay, torch.device("cuda"), iters, warmup)


def cycled_graph_us(fn, items, reps: int, iters: int) -> tuple[float, float]:
    """Median / min us per call of one CUDA graph of ``reps`` calls ``fn(items[r % n])``: the
    items (say, copies of a weight that together exceed the L2) cycle, so each call reads its
    operand from HBM as inside a model."""
    def seq():
        for r in range(reps):
            fn(items[r % len(items)])
    med, best = _graph_ms(seq, iters, 3)
    return med * 1e3 / reps, best * 1e3 / reps


def _phases(smp, counts, frame, ids, tmask, state, sv, noise, iters, warmup):
    """Graph-replay ms of a sampler's prefill alone and of one cached action step alone."""
    with torch.no_grad():
        lat = smp._encode(frame)
        Hz = next(iter(noise.values())).shape[1]
        reserve = smp.kv_reserve(Hz)
        args = (counts, lat, ids, tmask, state, sv)
        cache = smp.prefill(*args, reserve=reserve)
        a_sig = torch.full((frame.shape[0], Hz), 0.5, device=frame.device)
        pre = _graph_ms(lambda: smp.prefill(*args, reserve=reserve), iters, warmup)[0]
        step = _graph_ms(lambda: smp._step(cache, noise, a_sig), iters, warmup)[0]
    return {"prefill_ms": pre, "action_step_ms": step, "steps": smp.steps,
            "prefill_plus_steps_ms": pre + smp.steps * step}


def card_path(out: str | None, prefix: str, device_name: str) -> str:
    """``out``, or benchmarks/results/<prefix>_<device name, non-alphanumerics as _>.json."""
    return out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                               prefix + "_" + "".join(c if c.isalnum() else "_"
                                                      for c in device_name) + ".json")


def write_json(path: str, obj) -> None:
    """Write ``obj`` to ``path`` atomically (a temporary file renamed over it), so a run killed
    mid-write leaves the previous results whole."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


def split_list(text: str) -> list[str]:
    """Split a --modes / --presets list on commas outside [...]: the commas of a fused mode's
    tile spec, "fused+cudagraph[bn=64,atomic=1]", stay with it."""
    return re.split(r",(?![^\[]*\])", text)


def _sampler(model, tok, steps, mode, pdl):
    """``mode`` may carry options in brackets: ``fused+cudagraph[bk=64,bn=32]``, the fused mode
    with those tile sizes; ``streams=1`` / ``streams=0`` among them (any compiled static-KV
    mode, e.g. ``compilefull+cudagraph[streams=0]``), the two-stream prefill on / off (default:
    the sampler's, on in the CUDA-graph modes on a GPU); ``overlap=1`` / ``overlap=0`` the first
    Euler step beside the prefill on a third stream on / off (``ActionSampler(overlap_first_step=
    ...)``; default: the sampler's, on in ``fused+cudagraph`` with the two-stream prefill)."""
    base, _, spec = mode.partition("[")
    items = [i.strip() for i in spec.rstrip("]").split(",") if i.strip()]
    streams = True if "streams=1" in items else (False if "streams=0" in items else None)
    overlap = True if "overlap=1" in items else (False if "overlap=0" in items else None)
    options = ("streams=0", "streams=1", "overlap=0", "overlap=1")
    tiles = [i for i in items if i not in options]
    blocks = None
    if tiles:
        from uniwam_policy.fused import Blocks

        blocks = Blocks.from_spec(",".join(tiles))
    return ActionSampler(model, tok, steps, base, pdl=pdl, fused_blocks=blocks,
                         prefill_streams=streams, overlap_first_step=overlap)


def latency_setup(preset, dev, dtype, layers: int | None = None):
    """The latency benchmarks' model and inputs: random weights (seed 0) in ``dtype``, one manip
    and one nav row, a random frame, two instructions, a random state, and noise of the
    horizon; ``layers``: that many layers instead of the preset's. -> (cfg, model, tokenizer,
    counts, frame, text_ids, text_mask, state, state_valid, noise)."""
    cfg = _preset(preset)
    if layers is not None:
        cfg = cfg.replace(model={"layers": layers})
    torch.manual_seed(0)
    with torch.device(dev):
        model = UniWAM(cfg)
        tok = build_tokenizer(cfg.tokenizer)
    model = model.to(dtype).eval()
    tok = tok.to(dtype).eval()
    counts = {"manip": 1, "nav": 1}
    B = 2
    h, w = cfg.tokenizer.canvas_hw
    g = torch.Generator().manual_seed(0)
    frame = (torch.rand(B, 3, h, w, generator=g) * 2 - 1).to(dev, dtype)
    ids, tmask = model.text.tokenize(["pick up the red cup", "go to the kitchen table"])
    state = torch.randn(B, cfg.model.state_dim, generator=g).to(dev, dtype)
    sv = torch.ones(B, dtype=torch.bool, device=dev)
    noise = {s: torch.randn(1, cfg.model.horizon, STREAM_DIMS[s], generator=g).to(dev)
             for s in ("manip", "nav")}
    return cfg, model, tok, counts, frame, ids.to(dev), tmask.to(dev), state, sv, noise


def _fp32_reference(model, tok, steps, counts, frame, ids, tmask, state, sv, noise) -> dict:
    """The eager sampler's call on an fp32 copy of ``model`` / ``tok`` (the same weights, cast
    up) with the inputs cast up: what the low-precision calls approximate."""
    import copy

    with torch.no_grad():
        m32, t32 = copy.deepcopy(model).float(), copy.deepcopy(tok).float()
        out = ActionSampler(m32, t32, steps, "eager")(counts, frame.float(), ids, tmask,
                                                      state.float(), sv, noise)
    del m32, t32
    if frame.is_cuda:
        torch.cuda.empty_cache()
    return {s: v.float() for s, v in out.items()}


def max_abs_diff(out: dict, ref: dict) -> float:
    """Largest |out - ref| over the streams of two {stream: tensor} results."""
    return max(float((out[s].float() - ref[s].float()).abs().max()) for s in out)


def bench_latency(preset, dev, dtype, modes, iters, warmup, profile=False, deadline=None,
                  eager_iters=None, on_mode=None, pdl=None, fp32_ref=False):
    """``on_mode(res)`` is called after every mode with the partial result (to save it);
    ``pdl`` is the samplers' programmatic-dependent-launch setting (None: their default).
    Every CUDA-graph mode also gets its ``phases`` (prefill alone, one step alone).
    ``fp32_ref``: every mode's and the eager call's largest difference to the eager sampler
    on an fp32 copy of the model too (which of two low-precision calls is nearer the truth)."""
    cfg, model, tok, counts, frame, ids, tmask, state, sv, noise = latency_setup(preset, dev,
                                                                                dtype)
    B, Hz = frame.shape[0], cfg.model.horizon
    steps = cfg.train.inference_steps
    res = {"preset": preset, "action_cross_attn": cfg.model.action_cross_attn, "dtype": str(dtype).replace("torch.", ""), "rows": B,
           "video_tokens_per_row": cfg.tokens_per_latent + cfg.model.n_learnable,
           "horizon": Hz, "euler_steps": steps, "params": model.param_counts(),
           "tokenizer_params": sum(p.numel() for p in tok.parameters()), "modes": {}}
    eager = ActionSampler(model, tok, steps, "eager")
    with torch.no_grad():
        lat = tok.encode_current(frame)
        cache = model.prefill(counts, lat, ids, tmask, state, sv)
        a_sig = torch.full((B, Hz), 0.5, device=dev)
        parts = {
            "encode_ms": _median_ms(lambda: tok.encode_current(frame), dev, iters, warmup)[0],
            "prefill_ms": _median_ms(lambda: model.prefill(counts, lat, ids, tmask, state, sv),
                                     dev, iters, warmup)[0],
            "action_step_ms": _median_ms(lambda: model.action_step(cache, noise, a_sig), dev,
                                         iters, warmup)[0],
        }
    res["eager_breakdown"] = parts
    if profile == "eager" and dev.type == "cuda":
        res["profile_top_kernels_one_call"] = _profile(
            lambda: eager(counts, frame, ids, tmask, state, sv, noise))
    ref = eager(counts, frame, ids, tmask, state, sv, noise)
    ref32 = None
    if fp32_ref and dtype != torch.float32:
        ref32 = _fp32_reference(model, tok, steps, counts, frame, ids, tmask, state, sv, noise)
        res["eager_max_abs_diff_vs_fp32"] = max_abs_diff(ref, ref32)
    best_mode, best_ms, samplers = None, float("inf"), {}
    for mode in modes:
        if deadline is not None and time.time() > deadline:
            res["modes"][mode] = {"skipped": "time budget (--budget-s) spent"}
            print(f"  {preset} {mode}: skipped (budget)", flush=True)
            continue
        t0 = time.perf_counter()
        try:
            smp = eager if mode == "eager" else _sampler(model, tok, steps, mode, pdl)
            out = smp(counts, frame, ids, tmask, state, sv, noise)  # build / capture / compile
            setup_s = time.perf_counter() - t0
            n_it = eager_iters if (mode == "eager" and eager_iters) else iters
            med, best = _median_ms(lambda smp=smp: smp(counts, frame, ids, tmask, state, sv, noise), dev,
                                   n_it, warmup)
            res["modes"][mode] = {"median_ms": med, "min_ms": best, "setup_s": setup_s,
                                  "iters": n_it, "max_abs_diff_vs_eager": max_abs_diff(out, ref),
                                  "pdl": smp.pdl, "attn_impl": smp.attn_impl}
            if ref32 is not None:
                res["modes"][mode]["max_abs_diff_vs_fp32"] = max_abs_diff(out, ref32)
            samplers[mode] = smp
            if "cudagraph" in mode and dev.type == "cuda":
                try:  # where the call spends its time; a failure here keeps the mode's timing
                    ph = _phases(smp, counts, frame, ids, tmask, state, sv, noise, iters, warmup)
                except Exception as e:
                    ph = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
                res["modes"][mode]["phases"] = ph
            if "cudagraph" in mode and med < best_ms:
                best_mode, best_ms = mode, med
        except Exception as e:  # report, don't hide
            res["modes"][mode] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        print(f"  {preset} {mode}: {res['modes'][mode]}", flush=True)
        if on_mode is not None:
            on_mode(res)
    if best_mode is not None and dev.type == "cuda":
        res["best_mode"] = best_mode
        smp = samplers[best_mode]
        res["best_phases"] = res["modes"][best_mode]["phases"]
        if profile:
            try:
                res["best_profile_one_call"] = _profile(smp.graph_replay_only)
            except Exception as e:
                res["best_profile_one_call"] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        print(f"  {preset} best {best_mode}: {res.get('best_phases')}", flush=True)
    return res, model, cfg


def bench_train(preset, dev, batch, iters, warmup, compile_layers=False):
    cfg = get_preset(preset).replace(train={"batch_size": batch})
    torch.manual_seed(0)
    with torch.device(dev):
        model = UniWAM(cfg)
        tok = build_tokenizer(cfg.tokenizer)
    tok.requires_grad_(False).eval()
    if compile_layers:
        for layer in model.layers:
            layer.compile(fullgraph=True)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=dev.type == "cuda")
    b_nav = batch // 2
    fb = cfg.fake_batch(b_nav=b_nav, b_manip=batch - b_nav, seed=0)
    amp = dev.type == "cuda"
    g = torch.Generator().manual_seed(0)
    fb = {k: (v.to(dev) if torch.is_tensor(v) else v) for k, v in fb.items()}
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
        lat = tok.encode(torch.rand(batch, cfg.tokenizer.n_frames, 3, *cfg.tokenizer.canvas_hw,
                                    device=dev) * 2 - 1)

    def step():
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out = training_losses(model, tok, fb, cfg, g, dev, latents=lat)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    med, best = _median_ms(step, dev, iters, warmup)
    return {"preset": preset, "batch": batch, "amp_bf16": amp, "compiled_layers": compile_layers,
            "median_step_ms": med, "samples_per_s": batch / med * 1e3,
            "note": "policy step only (frozen-tokenizer latents precomputed; data loading "
                    "excluded)"}


def set_inductor_config(items: list[str]) -> dict:
    """["triton.enable_pdl=True", ...] -> set each torch._inductor.config entry; returns
    {key: value}. The value is a Python literal (True, 3, "x") or else taken as a string."""
    import ast

    from torch._inductor import config as ind

    done = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--inductor wants KEY=VALUE, got {item!r}")
        *parents, leaf = key.split(".")
        obj = ind
        for part in parents:
            obj = getattr(obj, part, None)
        if obj is None or not hasattr(obj, leaf):
            raise ValueError(f"--inductor {key!r}: torch._inductor.config has no such entry "
                             f"(torch {torch.__version__})")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        setattr(obj, leaf, value)
        done[key] = value
    return done


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--presets", default=None, help="comma list; default paper,small on GPU, "
                   "tiny,small on CPU")
    p.add_argument("--modes", default=None,
                   help="eager,cudagraph,compile,compile+cudagraph (compile ones last)")
    p.add_argument("--cpu", action="store_true", help="force CPU with tiny,small (fp32)")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--train-preset", default="small")
    p.add_argument("--train-batch", type=int, default=None)
    p.add_argument("--no-train", action="store_true")
    p.add_argument("--train-compile", action="store_true", help="also time compiled layers")
    p.add_argument("--profile", nargs="?", const="best", choices=("best", "eager"), default=None,
                   help="kernel-time table of one call of the fastest CUDA-graph mode (default) "
                        "or of one eager call")
    p.add_argument("--out", default=None)
    p.add_argument("--budget-s", type=float, default=None,
                   help="skip the remaining modes once this many seconds have passed")
    p.add_argument("--eager-iters", type=int, default=None,
                   help="timed calls for eager mode (slow at the paper scale)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (1 is steadier on a shared, oversubscribed host)")
    p.add_argument("--inductor", action="append", default=[], metavar="KEY=VALUE",
                   help="set a torch._inductor.config entry for the compiled modes, e.g. "
                        "triton.enable_pdl=True (repeatable; recorded in the results)")
    p.add_argument("--pdl", choices=("auto", "on", "off"), default="auto",
                   help="programmatic dependent launch in the compiled CUDA-graph modes (auto: "
                        "the sampler's default, on for compute capability >= 9.0)")
    p.add_argument("--fp32-ref", action="store_true",
                   help="also compare every call with the eager sampler on an fp32 copy of the "
                        "model (GPU: needs the model's memory twice over again)")
    a = p.parse_args(argv)
    inductor = set_inductor_config(a.inductor)
    pdl = {"auto": None, "on": True, "off": False}[a.pdl]
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.cpu:
        a.device = "cpu"
    dev = torch.device(a.device)
    gpu = dev.type == "cuda"
    if gpu and not torch.cuda.is_available():
        raise ValueError("--device cuda but CUDA is not available; use --cpu")
    presets = split_list(a.presets or ("paper,small" if gpu else "tiny,small"))
    if not gpu and "paper" in presets:
        raise ValueError("the paper preset (5.6B params) is GPU-only; use --presets tiny,small")
    modes = split_list(a.modes or ("eager,cudagraph" if gpu else "eager"))
    if not gpu and any(m != "eager" for m in modes):
        raise ValueError(f"modes {modes}: only eager runs on CPU")
    torch.backends.cuda.matmul.allow_tf32 = True
    name = torch.cuda.get_device_name(dev) if gpu else (platform.processor() or "cpu")
    if not gpu:
        torch.set_flush_denormal(True)
    dtype = torch.bfloat16 if gpu else torch.float32
    peaks = next((v for k, v in PEAKS.items() if k in name), None)
    out = {"device": name, "torch": torch.__version__, "host_cpus": os.cpu_count(),
           "threads": torch.get_num_threads(), "latency": [], "train": None,
           "peaks_assumed": {"flops": peaks[0], "bytes_per_s": peaks[1]} if peaks else None,
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "loadavg_start": os.getloadavg() if hasattr(os, "getloadavg") else None,
           "inductor_config": inductor}
    print(f"device: {name}", flush=True)
    path = a.out or os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "results",
        "inference_" + "".join(c if c.isalnum() else "_" for c in name).strip("_") + ".json")
    os.makedirs(os.path.dirname(path), exist_ok=True)

    deadline = time.time() + a.budget_s if a.budget_s else None

    def dump():
        with open(path, "w") as f:
            json.dump(out, f, indent=1)

    for pr in presets:
        pr, _, pm = pr.partition(":")  # e.g. "small:eager/cudagraph/compile+cudagraph"
        done = list(out["latency"])  # presets finished so far

        def partial(res, done=done):  # save the preset's modes as they finish
            out["latency"] = [*done, res]
            dump()

        res, model, cfg = bench_latency(pr, dev, dtype, pm.split("/") if pm else modes, a.iters,
                                        a.warmup, a.profile, deadline, a.eager_iters, partial, pdl,
                                        a.fp32_ref)
        out["latency"] = done
        if peaks:
            res["floor"] = _floor(model, cfg, res["rows"], res["euler_steps"],
                                  2 if dtype == torch.bfloat16 else 4, peaks)
        out["latency"].append(res)
        dump()
        print(json.dumps({k: v for k, v in res.items() if k != "params"}, indent=1), flush=True)
        del model
        if gpu:
            torch.cuda.empty_cache()
    if not a.no_train:
        tb = a.train_batch or (32 if gpu else 4)
        tp = a.train_preset if gpu else "tiny"
        out["train"] = bench_train(tp, dev, tb, max(5, a.iters // 2), 2)
        print(json.dumps(out["train"], indent=1), flush=True)
        dump()
        if a.train_compile:
            try:
                out["train_compiled"] = bench_train(tp, dev, tb, max(5, a.iters // 2), 3, True)
            except Exception as e:
                out["train_compiled"] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
            print(json.dumps(out["train_compiled"], indent=1), flush=True)
    out["loadavg_end"] = os.getloadavg() if hasattr(os, "getloadavg") else None
    dump()
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
