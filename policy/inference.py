"""Fast action sampling: encode the current frame once, prefill the per-layer video K/V, then
run a deterministic 10-step Euler sampler over the action tokens only (no CFG), both streams
packed in one batch. Prefix-conditioned asynchronous execution: committed actions are
re-imposed (clean, sigma = 0) at every step so a new chunk continues the executed motion.

Modes: ``eager``; ``compile`` (``torch.compile(mode="reduce-overhead")`` of the tokenizer
encoder, the prefill and the cached action step, compiled separately as in the report);
``cudagraph`` (one CUDA graph of the whole encode + prefill + 10 steps for fixed shapes);
``compile+cudagraph`` (the MoT layer compiled once, shared by all layers, inside that graph);
``compilefull+cudagraph`` (static KV buffers, the whole 30-layer prefill and action step each
compiled as one graph so elementwise work fuses across layer boundaries, inside the CUDA
graph); ``compilefull`` (the same without the CUDA graph: the compiled mode for CPUs. On one
core of a 2-core AMD EPYC VM a bare ``small`` sampler call drops from 134 to 92 ms; in the closed
loop, ``mm-storage-box`` with the shipped checkpoint, a whole policy call from 90 to 73 ms and an
episode's wall time by 9 %, after about 60 s of compilation in the first episode of each worker); ``autotune+cudagraph`` (the same with inductor's GEMM autotuning of the action step,
whose Triton matmuls can take the bias/activation/residual epilogues and avoid split-K
reduction kernels); ``flex+cudagraph`` (``compilefull+cudagraph`` with every attention through
FlexAttention, which inductor turns into generated Triton kernels, in place of cuDNN SDPA: the
step's attentions are tiny, 32 queries over at most 160 keys, where a fixed-cost library
kernel dominates); ``fused+cudagraph`` (``compilefull+cudagraph`` with each Euler step's action
layers run as the hand-written Triton kernels of :mod:`.fused`, 11 per layer instead of about
23; arch "mixed" only).

Programmatic dependent launch (``pdl``; default on for CUDA devices of compute capability 9.0
and up in the compiled CUDA-graph modes): inductor's Triton kernels launch while the kernel before
them drains (in ``fused+cudagraph`` the fused step's kernels as well). Measured on an H200
(2026-12-21, ``benchmarks/results/latency_trials_H200.json``): the paper preset's call from 36.9
to 35.4 ms, the same outputs. ``fused+cudagraph`` takes it to 29.2 ms, and to 26.5 ms with
``fused_blocks=fused.Blocks(bn=64, atomic=1)`` (``benchmarks/results/fused_H200.json``).

``prefill_streams`` (compiled static-KV modes; default on in the CUDA-graph ones on a GPU, for
every arch but "separate"): the prefill runs each layer's action expert on a side CUDA stream
beside the video expert (:mod:`.prefill`), a parallel branch of the captured graph. Measured on
an H100 (2026-12-22, ``benchmarks/results/fused_H100.json``): the paper preset's prefill from
9.26 to 8.18 ms, its whole ``fused+cudagraph[bn=64,atomic=1]`` call from 27.71 to 26.74 ms.

``overlap_first_step`` (default on in ``fused+cudagraph`` with the two-stream prefill): the first
Euler step runs on a third stream beside the prefill, each of its layers waiting only for that
layer's K/V. Measured on an H200 (2026-12-22, ``benchmarks/results/fused_overlap_2026-12-22.json``):
the paper call from 24.36 to 23.60 ms; on an H100 from 27.12 to 26.49 ms. In the compiled
static-KV modes the Euler update is compiled too (one kernel a step; 0.1 ms a call on an H200).
In ``fused+cudagraph`` the whole loop is ``FusedActionStep.integrate`` (``Blocks.io_kernel``, on
by default): the work between two steps (heads, update, prefix, encoders, the next step's first
LayerNorm) is one kernel, and with ``overlap_first_step`` all ten steps run on the side stream,
the first one's layers each waiting for its K/V. Measured on an H100 (2026-12-24,
``benchmarks/results/io_kernel_2026-12-24.json``): the paper call with ``[bn=64,atomic=1]``
22.20-22.24 -> 21.97-22.05 ms, with the defaults 24.86-24.99 -> 24.76-24.87 ms; the defaults then
22.77-22.80 ms, with the deterministic split-K's partials added by the next reader of the
residual (``benchmarks/results/split_sums_2026-12-24.json``, ``policy/fused.py``).

Static KV (``static_kv=True``, implied by the last five modes): the prefill allocates each
layer's K/V with the action slots after the context and every Euler step overwrites those
slots in place, instead of concatenating context and action keys anew in every layer and step.
Those modes also compute every layer's cross-attention keys/values of the text/state context in
one GEMM (:meth:`UniWAM.pack_context_kv`; 120 small GEMMs in one for the paper preset), from a
packed copy of those weights that the sampler refreshes when the model's weights change.
"""

from __future__ import annotations

import torch

from .config import other_stream
from .flow import inference_sigmas
from .model import UniWAM

__all__ = ["ActionSampler", "CPU_MODES", "MODES", "capture_graph", "compile_layers"]

MODES = ("eager", "compile", "cudagraph", "compile+cudagraph", "compilefull+cudagraph",
         "autotune+cudagraph", "flex+cudagraph", "fused+cudagraph", "compilefull")
CPU_MODES = ("eager", "compilefull")  # the others capture CUDA graphs or need CUDA's inductor paths
_STATIC_KV_MODES = ("compilefull+cudagraph", "autotune+cudagraph", "flex+cudagraph",
                    "fused+cudagraph", "compilefull")


def compile_layers(model: UniWAM, tokenizer=None) -> None:
    """torch.compile (inductor, no cudagraphs) of the packed MoT layer, shared by all layers
    (one code object, parameters lifted as inputs), and of the tokenizer's current-frame encoder.
    Idempotent."""
    for layer in model.layers:
        if not getattr(layer, "_uniwam_compiled", False):
            layer.forward = torch.compile(layer.forward, dynamic=False)
            layer._uniwam_compiled = True
    if tokenizer is not None and not getattr(tokenizer, "_uniwam_compiled", False):
        tokenizer.encode_current = torch.compile(tokenizer.encode_current, dynamic=False)
        tokenizer._uniwam_compiled = True


def capture_graph(fn, warmup: int = 2):
    """Run ``fn`` ``warmup`` times on a side stream (allocations, compilation), then capture one
    call in a CUDA graph. -> (graph, output of the captured call, valid after each replay)."""
    s = torch.cuda.Stream()
    s.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(s):
        for _ in range(warmup):
            fn()
    torch.cuda.current_stream().wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with torch.cuda.graph(g):
        out = fn()
    return g, out


def euler_update(x: dict, v: dict, dt: torch.Tensor) -> dict:
    """One Euler step per stream in fp32: x + dt * v. ``dt`` is a 0-d fp32 tensor, so one
    compiled graph serves every step (a Python float would be specialised per step)."""
    return {s: x[s] + dt * v[s].float() for s in x}


def pdl_supported(device: torch.device) -> bool:
    """Programmatic dependent launch needs a CUDA device of compute capability 9.0+ (Hopper)."""
    return device.type == "cuda" and torch.cuda.get_device_capability(device)[0] >= 9


class ActionSampler:
    def __init__(self, model: UniWAM, tokenizer, steps: int = 10, mode: str = "eager",
                 use_cache: bool = True, static_kv: bool | None = None, pdl: bool | None = None,
                 fused_blocks=None, prefill_streams: bool | None = None,
                 overlap_first_step: bool | None = None):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        dev = next(model.parameters()).device
        if pdl is None:  # only the whole-graph compiled modes (the Triton kernels' launches)
            pdl = mode in _STATIC_KV_MODES and "cudagraph" in mode and pdl_supported(dev)
        elif pdl and not (mode in _STATIC_KV_MODES and pdl_supported(dev)):
            raise ValueError(f"pdl=True needs a compiled static-KV mode {_STATIC_KV_MODES} on a "
                             f"CUDA device of compute capability >= 9.0; got mode {mode!r} on {dev}")
        if fused_blocks is not None and mode != "fused+cudagraph":
            raise ValueError(f"fused_blocks is for mode 'fused+cudagraph', not {mode!r}")
        if mode != "eager" and not use_cache:
            raise ValueError("compile/cudagraph modes need use_cache=True")
        if static_kv is None:
            static_kv = mode in _STATIC_KV_MODES
        if static_kv and not use_cache:
            raise ValueError("static_kv=True needs use_cache=True")
        if prefill_streams and mode not in _STATIC_KV_MODES:
            raise ValueError(f"prefill_streams=True is for the compiled static-KV modes "
                             f"{_STATIC_KV_MODES}, not {mode!r}")
        if prefill_streams is None:  # on where it was measured to help: CUDA graphs on a GPU
            prefill_streams = (mode in _STATIC_KV_MODES and "cudagraph" in mode
                               and dev.type == "cuda" and model.arch != "separate"
                               and model.cfg.model.n_learnable > 0)
        self.prefill_streams = bool(prefill_streams)
        can_overlap = mode == "fused+cudagraph" and self.prefill_streams
        if overlap_first_step and not can_overlap:
            raise ValueError(f"overlap_first_step=True needs mode 'fused+cudagraph' with the "
                             f"two-stream prefill (prefill_streams=True); got mode {mode!r}, "
                             f"prefill_streams={self.prefill_streams}")
        if overlap_first_step is None:  # on where measured to help (H100 and H200)
            overlap_first_step = can_overlap
        self.overlap_first_step = bool(overlap_first_step)
        self._first_streams: dict = {}
        self.model, self.tokenizer, self.steps, self.mode = model, tokenizer, steps, mode
        self.use_cache, self.static_kv, self.pdl = use_cache, bool(static_kv), bool(pdl)
        self.attn_impl = "flex" if mode == "flex+cudagraph" else "sdpa"
        self.k = model.cfg.train.sigma_k
        self.sigmas = [float(s) for s in inference_sigmas(steps, self.k)]
        self._encode = tokenizer.encode_current
        self._prefill = model.prefill
        self._step = model.action_step
        self._update = euler_update
        self._tables: dict = {}
        if mode == "compile":  # report: encoder, prefill and cached step compiled separately
            self._encode = torch.compile(tokenizer.encode_current, mode="reduce-overhead")
            self._prefill = torch.compile(model.prefill, mode="reduce-overhead")
            self._step = torch.compile(model.action_step, mode="reduce-overhead")
        elif mode == "compile+cudagraph":  # fused layer kernels, one manual graph for the call
            compile_layers(model, tokenizer)
            self._encode = tokenizer.encode_current
        elif mode in _STATIC_KV_MODES:  # whole prefill / step graphs (cross-layer fusion)
            opts = {"triton.enable_pdl": True} if self.pdl else {}
            self._encode = torch.compile(tokenizer.encode_current, dynamic=False, options=opts)
            if prefill_streams:  # the action expert's small kernels beside the video GEMMs
                from .prefill import TwoStreamPrefill

                self._prefill = TwoStreamPrefill(model, options=opts)
            else:
                self._prefill = torch.compile(model.prefill, dynamic=False, options=opts)
            # autotune only the step: its GEMMs are small (M = rows x H) and run 10x per call;
            # the prefill's are large and bandwidth-bound, where cuBLAS is already good
            if mode == "autotune+cudagraph":
                from torch._inductor import list_mode_options

                opts = {**list_mode_options("max-autotune-no-cudagraphs"), **opts}
            # the Euler update and its sigma tables as one fused kernel a step instead of ~7
            self._update = torch.compile(euler_update, dynamic=False,
                                         options={"triton.enable_pdl": True} if self.pdl else {})
            if mode == "fused+cudagraph":
                from .fused import FusedActionStep

                self._step = FusedActionStep(model, fused_blocks, pdl=self.pdl, compile_io=True)
            else:
                self._step = torch.compile(model.action_step, dynamic=False, options=opts)
        self._graphs: dict = {}
        # static-KV modes: every layer's context K/V in one GEMM (UniWAM.pack_context_kv), from
        # a copy of those weights that each call re-packs in place if the model's changed
        self._ctx_kv = model.pack_context_kv() if self.static_kv else None
        self._ctx_kv_key = self._ctx_kv_params()

    def _ctx_kv_params(self) -> tuple:
        """(storage, in-place version) of every packed weight: a changed entry (weights
        loaded, trained or replaced since packing) means the packed copy is stale."""
        if self._ctx_kv is None:
            return ()
        return tuple((p.data_ptr(), p._version) for lin in self.model.context_kv_linears()
                     for p in (lin.weight, lin.bias))

    def _refresh_ctx_kv(self) -> None:
        key = self._ctx_kv_params()
        if key == self._ctx_kv_key:
            return
        w = self.model.context_kv_linears()[0].weight
        if (self._ctx_kv[0].dtype, self._ctx_kv[0].device) == (w.dtype, w.device):
            self.model.pack_context_kv(out=self._ctx_kv)  # in place: captured graphs see it
        else:  # the model moved or changed dtype: its graphs hold stale pointers as well
            self._ctx_kv = self.model.pack_context_kv()
            self._graphs.clear()
        self._ctx_kv_key = self._ctx_kv_params()

    def prefill(self, counts, lat, text_ids, text_mask, state, state_valid, reserve: int):
        """The prefill as this sampler runs it (its compiled form and packed context K/V)."""
        return self._prefill(counts, lat, text_ids, text_mask, state, state_valid,
                             reserve=reserve, ctx_kv=self._ctx_kv)

    def _sigma_tables(self, B: int, Hz: int, P: int, dev: torch.device):
        """-> sigma (steps, B, Hz) fp32, each step's noise level of the actions (0 on the
        committed prefix), and dt (steps,) fp32, sigma_{i+1} - sigma_i. Made once per shape,
        outside any graph capture (a capture is always preceded by warm-up calls)."""
        key = (B, Hz, P, dev)
        if key not in self._tables:
            s = torch.tensor(self.sigmas, dtype=torch.float32)
            sigma = s[:-1, None, None].expand(self.steps, B, Hz).clone()
            sigma[:, :, :P] = 0.0
            dt = torch.tensor([b - a for a, b in zip(self.sigmas[:-1], self.sigmas[1:], strict=True)],
                              dtype=torch.float32)  # rounded once, as a Python float would be
            self._tables[key] = (sigma.to(dev), dt.to(dev))
        return self._tables[key]

    def _step_times(self, sigma, counts) -> list:
        """Each Euler step's keyword arguments for ``self._step``: the fused step's time terms
        of all steps in one pass (``FusedActionStep.time_terms``), else none."""
        batched = getattr(self._step, "time_terms", None)
        if batched is None:
            return [{} for _ in range(self.steps)]
        return [{"time": t} for t in batched(sigma, counts)]

    def _prefill_on_main(self, args, reserve: int, dev: torch.device):
        """The prefill on the current stream, recording an event after each layer's K/V, and
        the side stream for the action steps, ordered after everything enqueued so far (the
        encoded frame, the noise with its prefix, the sigmas). -> (main, side, cache, events)."""
        main = torch.cuda.current_stream(dev)
        if dev not in self._first_streams:
            # default priority: the highest was no faster (23.70 against 23.60 ms, H200)
            self._first_streams[dev] = torch.cuda.Stream(dev)
        first = self._first_streams[dev]
        first.wait_stream(main)
        done = [torch.cuda.Event() for _ in self.model.layers]
        cache = self._prefill(*args, reserve=reserve, ctx_kv=self._ctx_kv,
                              after_layer=lambda i, k, v: done[i].record(main))
        return main, first, cache, done

    def _prefill_beside_first_step(self, args, reserve: int, x, sigma):
        """The prefill on this stream (and its side stream), and the first Euler step on a
        third stream, each of its layers waiting only for that layer's K/V: the step's small
        latency-bound kernels fill the SMs the prefill's GEMMs leave idle instead of all
        following the prefill. sigma (steps, B, H). -> (cache, {stream: velocity of step 0},
        each step's keyword arguments (:meth:`_step_times`, made on the third stream, ahead of
        the prefill's first layer))."""
        a_sig = sigma[0]
        main, first, cache, done = self._prefill_on_main(args, reserve, a_sig.device)
        with torch.cuda.stream(first):
            step_kw = self._step_times(sigma, args[0])
            v = self._step(cache, x, a_sig, wait_layer=lambda i: first.wait_event(done[i]),
                           **step_kw[0])
        main.wait_stream(first)
        # Allocator safety without record_stream: x and a_sig (made on this stream) stay
        # referenced until after the join; the step's outputs, made on ``first``, are read here
        # after the join, and ``first`` allocates again only in the next call, after its
        # wait_stream(main) above has ordered it behind every such read (so do the time terms).
        return cache, v, step_kw

    def _integrates(self) -> bool:
        """Whether the Euler loop runs as ``FusedActionStep.integrate`` (``Blocks.io_kernel``)."""
        return self.mode == "fused+cudagraph" and bool(self._step.blocks.io_kernel)

    def _fused_integrate(self, args, x, sigma, dt, prefix, P):
        """Prefill, then every Euler step through ``FusedActionStep.integrate``: the work
        between two steps is one kernel. With ``overlap_first_step`` the whole loop runs on the
        side stream, its first step's layers each waiting only for that layer's K/V (as in
        :meth:`_prefill_beside_first_step`). x {stream: (B_s, H, dim) fp32}, prefix imposed."""
        reserve = self.kv_reserve(sigma.shape[2])
        x = {s: v.contiguous() for s, v in x.items()}
        pre = {s: v.clone() for s, v in x.items()} if P else None  # x[:, :P] is the prefix
        if not self.overlap_first_step:
            cache = self.prefill(*args, reserve=reserve)
            return self._step.integrate(cache, x, sigma, dt, prefix=pre, P=P)
        main, first, cache, done = self._prefill_on_main(args, reserve, dt.device)
        with torch.cuda.stream(first):
            self._step.integrate(cache, x, sigma, dt, prefix=pre, P=P,
                                 wait_layer=lambda i: first.wait_event(done[i]))
        main.wait_stream(first)
        # x, pre and the cache were made on main and stay referenced past the join; what the
        # loop allocates on ``first`` (its time terms, the key mask) is freed on its return,
        # to ``first``'s own pool, whose next user is ordered after it on that stream
        return x

    def kv_reserve(self, H: int) -> int:
        """Action slots the prefill reserves in each layer's K/V for horizon H (0: no static KV)."""
        return self.model.action_tokens(H) if self.static_kv else 0

    # ---------------------------------------------------------------------------------------
    @torch.no_grad()
    def _run(self, counts, frame, text_ids, text_mask, state, state_valid, noise, prefix, P):
        """frame (B, 3, H, W) in [-1, 1]; noise/prefix {stream: (B_s, Hz, dim)} normalised."""
        with self.model.attention_impl(self.attn_impl):
            return self._sample(counts, frame, text_ids, text_mask, state, state_valid, noise,
                                prefix, P)

    def _sample(self, counts, frame, text_ids, text_mask, state, state_valid, noise, prefix, P):
        model = self.model
        if self.mode == "compile":
            torch.compiler.cudagraph_mark_step_begin()
        lat = self._encode(frame)  # (B, C, 1, h, w)
        args = (counts, lat, text_ids, text_mask, state, state_valid)
        x = {s: v.float().clone() for s, v in noise.items()}  # integrate in fp32
        B = lat.shape[0]
        Hz = next(iter(x.values())).shape[1]
        if P:
            for s in x:
                x[s][:, :P] = prefix[s][:, :P].float()
        sigma, dt = self._sigma_tables(B, Hz, P, lat.device)
        if self._integrates():  # the fused step's whole loop (arch "mixed": nothing pinned)
            return self._fused_integrate(args, x, sigma, dt, prefix, P)
        v_first = None
        if self.use_cache and self.overlap_first_step:
            cache, v_first, step_kw = self._prefill_beside_first_step(
                args, self.kv_reserve(Hz), x, sigma)
        elif self.use_cache:
            cache = self.prefill(*args, reserve=self.kv_reserve(Hz))
            step_kw = self._step_times(sigma, counts)
        # Joint layouts ("unified", "concat"): a row whose other stream is not run in this call is
        # an unpaired row, which training gave a zero placeholder there, noised (sigma * eps) and
        # unsupervised. Those dims follow that placeholder's path instead of the model's
        # unsupervised velocity, which would drift them off anything training showed.
        lay = model.layout
        pinned = [(s, other_stream(s)) for s in x if lay.joint and not counts.get(other_stream(s))]
        eps_other = {(s, o): lay.get(s, o, x[s]).clone() for s, o in pinned}
        for i in range(self.steps):
            a_sig = sigma[i]
            if i == 0 and v_first is not None:
                v = v_first
            elif self.use_cache:
                v = self._step(cache, x, a_sig, **step_kw[i])
            else:
                v = model(counts, lat, x, a_sig, text_ids, text_mask, state, state_valid)[1]
            x = self._update(x, v, dt[i])
            for s, o in pinned:
                lay.put(s, o, x[s], self.sigmas[i + 1] * eps_other[(s, o)])
            if P:
                for s in x:
                    x[s][:, :P] = prefix[s][:, :P].float()
        return x

    def __call__(self, counts, frame, text_ids, text_mask, state, state_valid, noise,
                 prefix=None, P: int = 0):
        if P and prefix is None:
            raise ValueError(f"prefix length {P} given without prefix actions")
        counts = {s: int(n) for s, n in counts.items()}
        self._refresh_ctx_kv()
        if "cudagraph" not in self.mode:
            return self._run(counts, frame, text_ids, text_mask, state, state_valid, noise,
                             prefix, P)
        return self._graph_call(counts, frame, text_ids, text_mask, state, state_valid, noise,
                                prefix, P)

    # ---------------------------------------------------------------------------------------
    def _graph_call(self, counts, frame, text_ids, text_mask, state, state_valid, noise,
                    prefix, P):
        key = (tuple(sorted(counts.items())), P, tuple(frame.shape), tuple(text_ids.shape))
        if key not in self._graphs:
            static = {
                "frame": frame.clone(), "text_ids": text_ids.clone(),
                "text_mask": text_mask.clone(), "state": state.clone(),
                "state_valid": state_valid.clone(),
                "noise": {s: v.clone() for s, v in noise.items()},
                "prefix": {s: v.clone() for s, v in (prefix or noise).items()},
            }

            def fn():
                return self._run(counts, static["frame"], static["text_ids"],
                                 static["text_mask"], static["state"], static["state_valid"],
                                 static["noise"], static["prefix"], P)

            g, out = capture_graph(fn)
            self._graphs[key] = (g, static, out)
        g, static, out = self._graphs[key]
        static["frame"].copy_(frame)
        static["text_ids"].copy_(text_ids)
        static["text_mask"].copy_(text_mask)
        static["state"].copy_(state)
        static["state_valid"].copy_(state_valid)
        for s in noise:
            static["noise"][s].copy_(noise[s])
            if prefix is not None:
                static["prefix"][s].copy_(prefix[s])
        g.replay()
        return {s: v.clone() for s, v in out.items()}

    def graph_replay_only(self):
        """Replay the captured graph(s) without input copies (for profiling)."""
        for g, _, _ in self._graphs.values():
            g.replay()
