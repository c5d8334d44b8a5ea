"""Multi-process training with ``torch.distributed``: DDP (tiny/small) and FSDP (paper).

Launch::

    torchrun --nproc_per_node N -m uniwam_policy.train --distributed --preset small ...
    uniwam-sim train --distributed ...       # under torchrun (reads RANK / WORLD_SIZE / ...)

The process group is initialised from torchrun's environment: backend ``nccl`` with
``--device cuda`` (each rank uses ``cuda:LOCAL_RANK``), ``gloo`` on CPU.

Design (issue 8):

* **Global batch, split across ranks.** Every rank draws the *same* global batch of window
  indices with the single-process RNG stream ``default_rng([seed, step])``, packs it in the
  single-process order (manipulation rows first) and materialises only its contiguous share of
  rows ``np.array_split(range(B), world)[rank]``. The flow-matching noise (sigma_v, eps_v,
  sigma_a, prefix lengths, action noise) is drawn for the whole global batch from the
  single-process generator ``seed * 1_000_003 + step`` and each rank takes its rows. So a run
  on W ranks with global batch B sees exactly the samples and noise of a 1-process run with
  batch B, and every rank is deterministic given (seed, rank, step, world).
* **Group losses** use ``flow.group_loss``, which all-reduces the example counts: each rank
  returns ``sum_local * W / count_global`` and DDP/FSDP average gradients over W, so the
  gradient is that of ``sum_global / count_global`` (report: Training Objective). Because that
  all-reduce is a collective, every rank calls ``group_loss`` for every group every step, also
  for a stream it drew no sample of (on a zero-row prediction).
* **Unused streams stay in the graph.** A rank without rows of stream s adds ``0 * sum`` of
  every parameter that only rows of s use (:func:`stream_params`, which depends on
  ``ModelConfig.arch``) inside the wrapped module's forward (:class:`StepModule`). With the
  per-stream layouts ("mixed", "separate") that stream's prediction is the zero-row
  ``head_s(enc_s(zeros(0, H, dim_s)))`` plus that term; with the joint layouts ("unified",
  "concat") every row carries both streams' dims, so the term rides on a present stream's
  prediction. Arch "separate" has one action expert per stream in every ``MoTLayer``: a
  forward hook on each layer adds the term of the absent stream's expert to the layer's
  action output, inside the layer's own forward (where FSDP has its parameters unsharded).
  Every parameter then receives a (zero) gradient, so DDP runs with
  ``find_unused_parameters=False`` (no extra graph traversal each step, and no silently
  skipped all-reduce) and FSDP reduces the same parameters on every rank. When a stream is
  absent from the *global* batch the :func:`stream_params` gradients are set to ``None``
  after the reduction, as in a 1-process run (AdamW then skips them: no weight decay and no
  moment decay), so both runs stay identical.
* **Variants.** ``--variant NAME`` (``uniwam_policy.variants``) is applied to the preset as in
  ``train.main``; the objective follows ``model.layout`` (row widths, ``to_row`` for the joint
  layouts, ``act`` split of each group) exactly like ``objective.training_losses``.
* **FSDP** is FSDP2 (``torch.distributed.fsdp.fully_shard``, ``reshard_after_forward=True``,
  i.e. FULL_SHARD) applied per ``MoTLayer`` (transformer-layer wrapping) and then to the root.
* **Checkpoints** stay safetensors + JSON (``uniwam_policy.checkpoint``): the full model and
  optimizer state are gathered to rank 0 (``torch.distributed.checkpoint.state_dict`` with
  ``full_state_dict=True, cpu_offload=True``) and written in the single-process layout, so a
  distributed checkpoint resumes on any world size or in a single process and vice versa.
"""

from __future__ import annotations

import datetime
import json
import os
import sys
import tempfile
import time
import warnings

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .checkpoint import has_checkpoint, load_checkpoint, recover_checkpoint, save_checkpoint
from .config import STREAMS, UniWAMConfig, get_preset
from .data import collate, compute_norm_stats
from .model import UniWAM, pack_order
from .objective import draw_noise, encode_batch_video, group_losses, noised_inputs
from .sampler import StreamSampler

__all__ = [
    "DistEnv",
    "init_distributed",
    "default_strategy",
    "StepModule",
    "draw_global_noise",
    "rank_rows",
    "sharded_training_losses",
    "stream_params",
    "wrap_model",
    "train_distributed",
]


# --------------------------------------------------------------------------------------------
# process group
# --------------------------------------------------------------------------------------------
class DistEnv:
    def __init__(self, rank: int, world: int, local_rank: int, device: torch.device,
                 backend: str):
        self.rank, self.world, self.local_rank = rank, world, local_rank
        self.device, self.backend = device, backend

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str = "cpu") -> DistEnv:
    """Initialise the default process group from torchrun's env (RANK, WORLD_SIZE, ...)."""
    for k in ("RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT"):
        if k not in os.environ:
            raise RuntimeError(f"--distributed needs torchrun's environment ({k} is not set); "
                               "launch with `torchrun --nproc_per_node N -m uniwam_policy.train "
                               "--distributed ...`")
    rank, world = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    if torch.device(device).type == "cuda":
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
        backend = "nccl"
    else:
        dev, backend = torch.device("cpu"), "gloo"
    if not dist.is_initialized():
        kw = {"device_id": dev} if backend == "nccl" else {}
        dist.init_process_group(backend, timeout=datetime.timedelta(hours=2), **kw)
    return DistEnv(rank, world, local, dev, backend)


def default_strategy(preset: str) -> str:
    return "fsdp" if preset == "paper" else "ddp"


# --------------------------------------------------------------------------------------------
# the wrapped step: forward + keep-in-graph terms for streams this rank has no rows of
# --------------------------------------------------------------------------------------------
class StepModule(nn.Module):
    """Wraps :class:`UniWAM` so DDP/FSDP see one forward that touches every parameter."""

    def __init__(self, model: UniWAM):
        super().__init__()
        self.model = model
        # streams this rank has no rows of, during a forward (read by the layer hooks)
        self._absent: list[str] = []
        if model.arch == "separate":
            for layer in model.layers:
                # prepend: runs before FSDP's post-forward hook reshards the layer
                layer.register_forward_hook(_keep_expert_hook(self._absent), prepend=True)

    def forward(self, counts, lat_cur, noisy, tok_sig, ids, tmask, state, state_valid,
                noisy_fut, sig_v):
        m = self.model
        absent = [s for s in STREAMS if counts.get(s, 0) == 0]
        self._absent[:] = absent
        try:
            vid, vel = m(counts, lat_cur, noisy, tok_sig, ids, tmask, state, state_valid,
                         noisy_fut, sig_v)
        finally:
            self._absent.clear()
        H = m.cfg.model.horizon
        lay = m.layout
        for s in absent:
            keep = _zero_sum(stream_params(m, s, layers=False))
            if not lay.joint:
                z = lat_cur.new_zeros(0, H, lay.row_dim(s))
                vel[s] = m.action_head[s](m.action_enc[s](z)) + keep  # (0, H, dim_s)
            else:  # every row holds both streams' dims: ride on a present stream's prediction
                r = next(iter(vel))
                vel[r] = vel[r] + keep
        return vid, vel


def _zero_sum(params) -> torch.Tensor:
    """0 * the sum of ``params``: a zero scalar whose graph reaches each of them."""
    ps = list(params)
    tot = ps[0].sum()
    for p in ps[1:]:
        tot = tot + p.sum()
    return tot * 0.0


def _keep_expert_hook(absent: list[str]):
    """Forward hook of a ``MoTLayer`` (arch "separate"): the action experts of the streams in
    ``absent`` (no rows on this rank) join the graph with a zero term on the action output."""

    def hook(layer, args, out):
        xv, xa, k, v = out
        if not absent or xa is None:
            return None
        keep = _zero_sum(p for s in absent for p in layer.action[s].parameters())
        return xv, xa + keep, k, v

    return hook


# --------------------------------------------------------------------------------------------
# global batch -> rank rows, global noise -> rank slices
# --------------------------------------------------------------------------------------------
def rank_rows(B: int, world: int, rank: int) -> tuple[int, int]:
    """Contiguous rows [lo, hi) of the packed global batch owned by ``rank``."""
    if B < world:
        raise ValueError(f"global batch {B} < world size {world}: every rank needs a row")
    sizes = [len(a) for a in np.array_split(np.arange(B), world)]
    lo = int(sum(sizes[:rank]))
    return lo, lo + sizes[rank]


def _stream_of(sampler: StreamSampler):
    lut = []
    for ix in sampler.index:
        d = {}
        for e, s in zip(ix.ep.tolist(), ix.stream.tolist(), strict=True):
            d[e] = "nav" if s == 0 else "manip"
        lut.append(d)
    return lut


def draw_global_batch(sampler: StreamSampler, rng, B: int, lut=None):
    """-> (packed [(d, e, t)] manip rows first, global counts) exactly as ``collate`` packs."""
    lut = lut or _stream_of(sampler)
    picks = sampler.draw(rng, B)
    by = {s: [p for p in picks if lut[p[0]][p[1]] == s] for s in pack_order()}
    return by["manip"] + by["nav"], {s: len(by[s]) for s in pack_order()}


def draw_global_noise(cfg: UniWAMConfig, counts: dict[str, int], generator: torch.Generator):
    """All random draws of ``objective.training_losses`` for the global batch, in its order."""
    return draw_noise(cfg, counts, generator)


def _slice_noise(noise: dict, counts_g: dict[str, int], lo: int, hi: int) -> dict:
    Bm = counts_g["manip"]
    out = {k: noise[k][lo:hi] for k in ("sig_v", "eps_v", "sig_a", "P")}
    m_lo, m_hi = min(lo, Bm), min(hi, Bm)
    if m_hi > m_lo:
        out["eps_manip"] = noise["eps_manip"][m_lo:m_hi]
    n_lo, n_hi = max(lo, Bm) - Bm, max(hi, Bm) - Bm
    if n_hi > n_lo:
        out["eps_nav"] = noise["eps_nav"][n_lo:n_hi]
    return out


def sharded_training_losses(step_mod: nn.Module, core: UniWAM, tokenizer, batch: dict,
                            cfg: UniWAMConfig, noise: dict, device) -> dict[str, torch.Tensor]:
    """``objective.training_losses`` on this rank's rows with pre-drawn (sliced) noise.

    Same maths, term by term, for every ``ModelConfig`` (``core.layout``); differences: the
    noise comes from ``noise`` (see :func:`draw_global_noise`), and ``group_loss`` is called
    for both streams on every rank (a collective when distributed) even when this rank has no
    rows of a stream.
    """
    tc = cfg.train
    counts = batch["counts"]
    lat = encode_batch_video(tokenizer, batch["frames"].to(device), cfg)
    lat_cur, x_fut = lat[:, :, :1], lat[:, :, 1:]
    sig_v = noise["sig_v"].to(device)
    noisy_fut, v_star_v, tok_sig, noisy, vstar, valid = noised_inputs(core.layout, batch, x_fut, noise, device)
    ids, tmask = core.text.tokenize(batch["instruction"])
    vid, vel = step_mod(counts, lat_cur, noisy, tok_sig, ids.to(device), tmask.to(device),
                        batch["state"].to(device), batch["state_valid"].to(device), noisy_fut,
                        sig_v)
    return group_losses(core.layout, tc, vid, vel, v_star_v, vstar, valid, batch["video_valid"].to(device))


def stream_params(core: UniWAM, s: str, layers: bool = True) -> list[nn.Parameter]:
    """Parameters that only rows of stream ``s`` use (a 1-process step without such rows
    leaves exactly these without gradient). ``layers=False``: without the per-stream action
    experts inside each ``MoTLayer`` (arch "separate").

    - every arch: the learnable video tokens of s;
    - "mixed", "separate", "concat": the learnable action tokens of s ("unified" has one bank);
    - "mixed", "separate": the encoder and head of s ("concat" runs both on every row);
    - "separate": s's action DiT: positions, time MLP, output modulation, layer experts.
    """
    ps = [core.learn_video[s]]
    if s in core.learn_action:
        ps.append(core.learn_action[s])
    if not core.layout.joint:
        ps += [*core.action_enc[s].parameters(), *core.action_head[s].parameters()]
    if core.arch == "separate":
        ps += [core.action_pos[s], core.action_out_mod[s], *core.action_time[s].parameters()]
        if layers:
            ps += [p for layer in core.layers for p in layer.action[s].parameters()]
    return ps


# --------------------------------------------------------------------------------------------
# wrapping and full-state checkpoints
# --------------------------------------------------------------------------------------------
def wrap_model(core: UniWAM, env: DistEnv, strategy: str) -> nn.Module:
    step = StepModule(core)
    if strategy == "ddp":
        step.to(env.device)
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [env.device.index] if env.device.type == "cuda" else None
        return DDP(step, device_ids=ids, find_unused_parameters=False)
    if strategy == "fsdp":
        from torch.distributed.device_mesh import init_device_mesh
        from torch.distributed.fsdp import fully_shard

        # our outputs are Linear views that we never modify in place
        warnings.filterwarnings("ignore", message=".*returned a view tensor.*")
        mesh = init_device_mesh(env.device.type, (env.world,))
        for layer in core.layers:  # transformer-layer wrapping, FULL_SHARD semantics
            fully_shard(layer, mesh=mesh, reshard_after_forward=True)
        fully_shard(step, mesh=mesh, reshard_after_forward=True)
        return step
    raise ValueError(f"strategy must be 'ddp' or 'fsdp', got {strategy!r}")


def _sd_options(**kw):
    from torch.distributed.checkpoint.state_dict import StateDictOptions

    return StateDictOptions(full_state_dict=True, cpu_offload=True, **kw)


def _fqn_order(step_mod: nn.Module) -> list[str]:
    from torch.distributed.checkpoint.state_dict import get_model_state_dict  # noqa: F401

    inner = step_mod.module if hasattr(step_mod, "module") else step_mod
    return [n for n, _ in inner.named_parameters()]


class _Frozen:
    """Duck-typed stand-in so ``checkpoint.save_checkpoint`` writes gathered state dicts."""

    def __init__(self, sd):
        self._sd = sd

    def state_dict(self):
        return self._sd


def save_distributed(path, step_mod, core, opt, tokenizer, cfg, stats, state, env,
                     strategy: str) -> None:
    """Collective: gathers full state to rank 0, which writes the single-process layout."""
    if strategy == "ddp":
        if env.is_main:
            save_checkpoint(path, core, tokenizer, cfg, stats, state, opt)
        dist.barrier()
        return
    from torch.distributed.checkpoint.state_dict import (
        get_model_state_dict,
        get_optimizer_state_dict,
    )

    msd = get_model_state_dict(step_mod, options=_sd_options())
    osd = get_optimizer_state_dict(step_mod, opt, options=_sd_options())
    if env.is_main:
        order = _fqn_order(step_mod)
        idx = {n: i for i, n in enumerate(order)}
        msd = {k[len("model."):]: v for k, v in msd.items()}
        st = {idx[k]: v for k, v in osd["state"].items()}
        groups = [{**g, "params": [idx[p] for p in g["params"]]} for g in osd["param_groups"]]
        save_checkpoint(path, _Frozen(msd), tokenizer, cfg, stats, state,
                        _Frozen({"state": st, "param_groups": groups}))
    dist.barrier()


def load_optimizer_distributed(path, step_mod, opt, env, strategy: str) -> bool:
    """Restore AdamW state. DDP: every rank reads the files. FSDP: rank 0 reads the full
    state and broadcasts it tensor by tensor; each rank keeps its shard."""
    st_path = os.path.join(path, "optimizer.safetensors")
    js_path = os.path.join(path, "optimizer.json")
    if not (os.path.isfile(st_path) and os.path.isfile(js_path)):
        return False
    if strategy == "ddp":
        from .checkpoint import load_optimizer

        return load_optimizer(path, opt, env.device)
    from safetensors.torch import load_file
    from torch.distributed.checkpoint.state_dict import set_optimizer_state_dict

    full: dict = {}
    if env.is_main:
        order = _fqn_order(step_mod)
        with open(js_path) as f:
            groups = json.load(f)["param_groups"]
        flat = load_file(st_path)
        state: dict[str, dict] = {}
        for k, v in flat.items():
            i, name = k.split(".", 1)
            state.setdefault(order[int(i)], {})[name] = v
        for g in groups:
            g["params"] = [order[i] for i in g["params"]]
            if "betas" in g:
                g["betas"] = tuple(g["betas"])
        full = {"state": state, "param_groups": groups}
    set_optimizer_state_dict(step_mod, opt, full,
                             options=_sd_options(broadcast_from_rank0=True))
    return True


def _load_light(path: str):
    """cfg, tokenizer, stats of a checkpoint without reading the UniWAM weights."""
    from safetensors import safe_open

    from .data import NormStats
    from .tokenizer import build_tokenizer

    with open(os.path.join(path, "config.json")) as f:
        cfg = UniWAMConfig.from_dict(json.load(f))
    stats = NormStats.load(os.path.join(path, "norm_stats.json"))
    tok = build_tokenizer(cfg.tokenizer)
    with safe_open(os.path.join(path, "model.safetensors"), "pt") as f:
        tsd = {k[len("tokenizer."):]: f.get_tensor(k) for k in f.keys()
               if k.startswith("tokenizer.")}
    tok.load_state_dict(tsd, strict=True)
    return tok, cfg, stats


def shard_from_rank0(core: UniWAM | None, cfg: UniWAMConfig, env: DistEnv) -> nn.Module:
    """FSDP: only rank 0 holds full weights (``core``); every rank builds the model on the meta
    device, shards it, and receives its shards from rank 0."""
    from torch.distributed.checkpoint.state_dict import set_model_state_dict

    full = {f"model.{k}": v for k, v in core.state_dict().items()} if env.is_main else {}
    with torch.device("meta"):
        meta = UniWAM(cfg)
    step_mod = wrap_model(meta, env, "fsdp")
    step_mod.to_empty(device=env.device)
    set_model_state_dict(step_mod, full, options=_sd_options(broadcast_from_rank0=True))
    return step_mod


# --------------------------------------------------------------------------------------------
# the training loop
# --------------------------------------------------------------------------------------------
def _broadcast_module(mod: nn.Module) -> None:
    for t in mod.state_dict().values():
        if torch.is_tensor(t):
            dist.broadcast(t, 0)


def train_distributed(args) -> int:
    """Body of ``uniwam-sim train --distributed`` (``args`` from ``train.build_parser``)."""
    from .tokenizer import build_tokenizer
    from .train import (
        LOG_KEYS,
        adopt_tokenizer,
        check_resume_seed,
        load_sources,
        lr_at,
        plot_losses,
        resume_log,
        train_tokenizer,
    )

    env = init_distributed(args.device)
    dev = env.device
    try:
        torch.set_flush_denormal(True)
        if env.is_main:
            os.makedirs(args.out, exist_ok=True)
            recover_checkpoint(args.out)  # a save killed midway: finish it or drop it
        dist.barrier()
        torch.manual_seed(args.seed)
        resumed = has_checkpoint(args.out)
        dist.barrier()  # every rank has looked before rank 0 writes anything
        state = {"step": 0, "seed": args.seed, "preset": args.preset,
                 "tokenizer_trained": False,
                 "variants": list(getattr(args, "variant", []))}
        if resumed:
            with open(os.path.join(args.out, "train_state.json")) as f:
                state = json.load(f)
            check_resume_seed(state, args.seed, args.out)  # every rank raises alike
            if int(state.get("step", 0)) >= args.steps:  # every rank reads the same file
                if env.is_main:  # a finished run is left untouched (as in train.main)
                    print(f"{args.out}: already trained to step {state['step']} "
                          f"(--steps {args.steps}); nothing to do", file=sys.stderr)
                return 0
        strategy = args.strategy or default_strategy(state.get("preset") or args.preset)
        # FSDP: ranks other than 0 never hold the full model (paper: 22.6 GB fp32 + 45 GB AdamW)
        light = strategy == "fsdp" and not env.is_main
        if resumed and light:
            tokenizer, cfg, stats = _load_light(args.out)
            core = None
        elif resumed:
            core, tokenizer, cfg, stats, state = load_checkpoint(args.out, "cpu")
        else:
            from .variants import apply as apply_variants

            cfg = apply_variants(get_preset(args.preset), *state["variants"])
        if resumed and state.get("preset") not in (None, args.preset) and env.is_main:
            print(f"note: resuming a {state['preset']!r} checkpoint from {args.out} "
                  f"(ignoring --preset {args.preset})", file=sys.stderr)
        over = {k: v for k, v in {
            "batch_size": args.batch_size, "tokenizer_steps": args.tokenizer_steps,
            "lr": args.lr, "log_every": args.log_every, "ckpt_every": args.ckpt_every}.items()
            if v is not None}
        if over:
            cfg = cfg.replace(train=over)
        sources = load_sources(args.data, cfg, args.seed)
        sampler = StreamSampler(sources, cfg)
        progress = env.is_main and not args.no_progress
        if not resumed:
            if light:
                with torch.device("meta"):
                    core = UniWAM(cfg)  # consumes no RNG; rank 0's weights arrive at sharding
            else:
                core = UniWAM(cfg)
            tokenizer = build_tokenizer(cfg.tokenizer)
            stats = compute_norm_stats(sources, cfg, seed=args.seed)
            if args.tokenizer_from:  # every rank reads the same weights
                tokenizer = adopt_tokenizer(args.tokenizer_from, cfg, state)
                if env.is_main:
                    save_checkpoint(args.out, core, tokenizer, cfg, stats, state)
                dist.barrier()
        tokenizer.to(dev)
        if not state.get("tokenizer_trained"):
            # every rank runs the same deterministic tokenizer phase (no idle wait), then
            # rank 0's result is broadcast in case a GPU run is not bitwise reproducible
            with tempfile.TemporaryDirectory() as scratch:
                train_tokenizer(tokenizer, sampler, cfg, args.seed, dev,
                                args.out if env.is_main else scratch, progress)
            _broadcast_module(tokenizer)
            state["tokenizer_trained"] = True
            if env.is_main:
                save_checkpoint(args.out, core, tokenizer, cfg, stats, state)
            dist.barrier()
        tokenizer.requires_grad_(False).eval()
        state.update(world_size=env.world, strategy=strategy)

        tc = cfg.train
        if strategy == "ddp":
            core.to(dev)  # fully_shard moves (its shards of) the parameters itself
        if strategy == "fsdp":
            step_mod = shard_from_rank0(core, cfg, env)
            core = step_mod.model
        else:
            step_mod = wrap_model(core, env, strategy)
        opt = torch.optim.AdamW(core.parameters(), lr=tc.lr, weight_decay=tc.weight_decay,
                                betas=(0.9, 0.99))
        if resumed:
            load_optimizer_distributed(args.out, step_mod, opt, env, strategy)
        if args.compile:
            for layer in core.layers:
                layer.compile(fullgraph=strategy == "ddp")
        log_path = os.path.join(args.out, "train_log.jsonl")
        start, total = int(state["step"]), args.steps
        amp = dev.type == "cuda"
        lut = _stream_of(sampler)
        B = tc.batch_size
        lo, hi = rank_rows(B, env.world, env.rank)
        it = range(start, total)
        if progress and start < total:
            from tqdm import tqdm

            it = tqdm(it, initial=start, total=total, desc=f"train x{env.world}",
                      dynamic_ncols=True)
        step_mod.train()
        t0 = time.time()
        deadline = None if args.max_minutes is None else t0 + 60.0 * args.max_minutes
        acc: dict[str, list[float]] = {k: [] for k in LOG_KEYS}
        t_log = t0 - resume_log(log_path, start) if env.is_main else t0  # time_s counts on
        log = open(log_path, "a") if env.is_main else None
        for step in it:
            rng = np.random.default_rng([args.seed, step])
            gen = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
            picks, counts_g = draw_global_batch(sampler, rng, B, lut)
            mine = [sampler.window(d, e, t) for d, e, t in picks[lo:hi]]  # + partner targets (joint)
            batch = collate(mine, cfg, stats)
            noise = _slice_noise(draw_global_noise(cfg, counts_g, gen), counts_g, lo, hi)
            lr = lr_at(step, total, tc.lr, tc.warmup_steps)
            for g in opt.param_groups:
                g["lr"] = lr
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
                losses = sharded_training_losses(step_mod, core, tokenizer, batch, cfg, noise,
                                                 dev)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            for s in STREAMS:  # absent from the global batch: no gradient, like 1 process
                if counts_g[s] == 0:
                    for p in stream_params(core, s):
                        p.grad = None
            gnorm = torch.nn.utils.clip_grad_norm_(core.parameters(), tc.grad_clip)
            if hasattr(gnorm, "full_tensor"):
                gnorm = gnorm.full_tensor()
            opt.step()
            vals = torch.stack([losses[k].detach().float() for k in LOG_KEYS]).cpu()
            # one more term: whether this rank is past --max-minutes, so all ranks stop together
            late = float(deadline is not None and time.time() > deadline)
            vals = torch.cat([vals, torch.tensor([late])])
            if env.backend == "nccl":
                vals = vals.to(dev)
            dist.all_reduce(vals)  # per-rank terms are sum_local * W / count_global
            vals = (vals / env.world).cpu()
            out_of_time = bool(vals[-1] > 0)
            for k, v in zip(LOG_KEYS, vals[:-1].tolist(), strict=True):
                acc[k].append(v)
            done = step + 1
            if done % tc.log_every == 0 or done == total or (out_of_time and acc["loss"]):
                if env.is_main:
                    row = {"step": done, **{k: float(np.mean(v)) for k, v in acc.items()},
                           "lr": lr, "grad_norm": float(gnorm), "n_nav": counts_g["nav"],
                           "n_manip": counts_g["manip"], "world_size": env.world,
                           "rank0_rows": batch["counts"],
                           "time_s": round(time.time() - t_log, 2)}
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    if progress:
                        it.set_postfix(loss=f"{row['loss']:.3f}")
                acc = {k: [] for k in LOG_KEYS}
            if done % tc.ckpt_every == 0 or done == total or out_of_time:
                state["step"] = done
                save_distributed(args.out, step_mod, core, opt, tokenizer, cfg, stats, state,
                                 env, strategy)
            if out_of_time and done < total:
                if env.is_main:
                    print(f"--max-minutes {args.max_minutes} reached at step {done}/{total}; "
                          f"checkpoint saved in {args.out}", file=sys.stderr)
                break
        if log is not None:
            log.close()
        if env.is_main and os.path.isfile(log_path):
            plot_losses(log_path, os.path.join(args.out, "loss_curve.png"))
        dist.barrier()
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0
