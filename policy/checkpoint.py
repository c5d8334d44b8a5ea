"""Checkpoints without pickle: safetensors for tensors, JSON for everything else.

A checkpoint directory holds::

    model.safetensors      UniWAM weights ("model.*") and frozen tokenizer ("tokenizer.*")
    config.json            UniWAMConfig.to_dict()
    norm_stats.json        q01/q99 per stream and for the state
    train_state.json       {"step", "seed", "preset", "tokenizer_trained", ...}
    optimizer.safetensors  AdamW moments (optional; for resume)
    optimizer.json         AdamW param groups (optional)

A save is all-or-nothing: the files are written (and fsynced) into the temporary sibling
folder ``.checkpoint.tmp``, which is then renamed to ``.checkpoint.new`` (the commit point);
its files are then moved over the old ones, ``train_state.json`` last. A kill while writing
leaves the old checkpoint with a ``.checkpoint.tmp`` that the next save or resume deletes; a
kill after the commit leaves a ``.checkpoint.new`` that :func:`recover_checkpoint` (called by
``save_checkpoint``, ``load_checkpoint`` and the trainers before they look) finishes moving in.
``has_checkpoint`` is False while a ``.checkpoint.new`` is pending.
"""

from __future__ import annotations

import json
import os
import shutil
from contextlib import suppress

import torch

from .config import UniWAMConfig
from .data import NormStats
from .model import UniWAM
from .tokenizer import build_tokenizer

__all__ = ["save_checkpoint", "load_checkpoint", "load_tokenizer", "has_checkpoint",
           "export_checkpoint", "recover_checkpoint", "write_text_atomic"]

_FILES = ("model.safetensors", "config.json", "norm_stats.json", "train_state.json")
# every file a save owns, in the order they are moved in (train_state.json last)
_OWNED = ("model.safetensors", "config.json", "norm_stats.json", "optimizer.safetensors",
          "optimizer.json", "train_state.json")
_STAGE, _COMMIT, _MANIFEST = ".checkpoint.tmp", ".checkpoint.new", "files.json"


def has_checkpoint(path: str) -> bool:
    return (not os.path.isdir(os.path.join(path, _COMMIT))
            and all(os.path.isfile(os.path.join(path, f)) for f in _FILES))


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text_atomic(path: str, text: str) -> None:
    """Replace ``path`` with ``text`` whole or not at all (tmp file, fsync, rename)."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_json(path: str, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1))


def _atomic_st(path: str, tensors: dict) -> None:
    from safetensors.torch import save_file

    tmp = path + ".tmp"
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp)
    _fsync(tmp)
    os.replace(tmp, path)


def _roll_forward(path: str) -> None:
    """Move a committed ``.checkpoint.new`` into ``path``. Idempotent, so a kill in here is
    finished by the next call (files already moved in are skipped)."""
    commit = os.path.join(path, _COMMIT)
    try:
        with open(os.path.join(commit, _MANIFEST)) as f:
            names = json.load(f)
    except FileNotFoundError:  # none pending, or killed after all was moved in
        with suppress(OSError):
            os.rmdir(commit)
        return
    for n in _OWNED:
        with suppress(FileNotFoundError):
            if n in names:
                os.replace(os.path.join(commit, n), os.path.join(path, n))
            else:  # a file of the old checkpoint that the new one lacks
                os.remove(os.path.join(path, n))
    _fsync(path)
    with suppress(FileNotFoundError):
        os.remove(os.path.join(commit, _MANIFEST))
        os.rmdir(commit)


def recover_checkpoint(path: str) -> None:
    """Finish a save that was killed after its commit point and delete the temporary folder of
    one killed before it. Only one process may save to or recover ``path`` at a time."""
    _roll_forward(path)
    shutil.rmtree(os.path.join(path, _STAGE), ignore_errors=True)


def save_checkpoint(path: str, model: UniWAM, tokenizer: torch.nn.Module, cfg: UniWAMConfig,
                    stats: NormStats, train_state: dict,
                    optimizer: torch.optim.Optimizer | None = None) -> None:
    """Write the checkpoint all-or-nothing (see the module docstring)."""
    os.makedirs(path, exist_ok=True)
    recover_checkpoint(path)
    stage = os.path.join(path, _STAGE)
    os.makedirs(stage)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"tokenizer.{k}": v for k, v in tokenizer.state_dict().items()})
    _atomic_st(os.path.join(stage, "model.safetensors"), tensors)
    _atomic_json(os.path.join(stage, "config.json"), cfg.to_dict())
    _atomic_json(os.path.join(stage, "norm_stats.json"), stats.to_json())
    if optimizer is not None:
        sd = optimizer.state_dict()
        ot = {}
        for idx, st in sd["state"].items():
            for k, v in st.items():
                ot[f"{idx}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
        if ot:
            _atomic_st(os.path.join(stage, "optimizer.safetensors"), ot)
        groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()}
                  for g in sd["param_groups"]]
        _atomic_json(os.path.join(stage, "optimizer.json"), {"param_groups": groups})
    _atomic_json(os.path.join(stage, "train_state.json"), train_state)
    _atomic_json(os.path.join(stage, _MANIFEST), sorted(set(os.listdir(stage)) & set(_OWNED)))
    _fsync(stage)
    os.rename(stage, os.path.join(path, _COMMIT))  # the commit point
    _fsync(path)
    _roll_forward(path)


def load_checkpoint(path: str, device: str | torch.device = "cpu",
                    optimizer: torch.optim.Optimizer | None = None):
    """-> (model, tokenizer, cfg, stats, train_state). Loads no pickle.

    With ``optimizer`` (built over ``model.parameters()``), its state is restored in place.
    A save committed but not yet moved in (killed) is finished first.
    """
    _roll_forward(path)
    if not has_checkpoint(path):
        raise ValueError(f"no checkpoint in {path!r} (needs {', '.join(_FILES)})")
    with open(os.path.join(path, "config.json")) as f:
        cfg = UniWAMConfig.from_dict(json.load(f))
    stats = NormStats.load(os.path.join(path, "norm_stats.json"))
    with open(os.path.join(path, "train_state.json")) as f:
        train_state = json.load(f)
    from safetensors.torch import load_file

    tensors = load_file(os.path.join(path, "model.safetensors"), device=str(device))
    model = UniWAM(cfg).to(device)
    tokenizer = build_tokenizer(cfg.tokenizer).to(device)
    msd = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
    tsd = {k[len("tokenizer."):]: v for k, v in tensors.items() if k.startswith("tokenizer.")}
    model.load_state_dict(msd, strict=True)
    tokenizer.load_state_dict(tsd, strict=True)
    if optimizer is not None:
        load_optimizer(path, optimizer, device)
    return model, tokenizer, cfg, stats, train_state


def load_tokenizer(path: str, tokenizer_cfg, device: str | torch.device = "cpu") -> torch.nn.Module:
    """The frozen video tokenizer of the checkpoint at ``path`` (weights and latent stats, cast
    to fp32), for a config whose ``TokenizerConfig`` must equal the checkpoint's."""
    _roll_forward(path)
    if not has_checkpoint(path):
        raise ValueError(f"no checkpoint in {path!r} (needs {', '.join(_FILES)})")
    with open(os.path.join(path, "config.json")) as f:
        theirs = UniWAMConfig.from_dict(json.load(f)).tokenizer
    if theirs != tokenizer_cfg:
        raise ValueError(f"the tokenizer in {path!r} was built for {theirs}, not {tokenizer_cfg}")
    from safetensors.torch import load_file

    tensors = load_file(os.path.join(path, "model.safetensors"), device=str(device))
    tokenizer = build_tokenizer(tokenizer_cfg).to(device)
    tokenizer.load_state_dict({k[len("tokenizer."):]: v.float() for k, v in tensors.items()
                               if k.startswith("tokenizer.")}, strict=True)
    return tokenizer


def load_optimizer(path: str, optimizer: torch.optim.Optimizer, device="cpu") -> bool:
    st_path = os.path.join(path, "optimizer.safetensors")
    js_path = os.path.join(path, "optimizer.json")
    if not (os.path.isfile(st_path) and os.path.isfile(js_path)):
        return False
    with open(js_path) as f:
        groups = json.load(f)["param_groups"]
    for g in groups:
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
    from safetensors.torch import load_file

    flat = load_file(st_path, device=str(device))
    state: dict[int, dict] = {}
    for k, v in flat.items():
        idx, name = k.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    return True


def export_checkpoint(src: str, dst: str, dtype: torch.dtype = torch.bfloat16) -> dict:
    """Copy a checkpoint for shipping: weights cast to ``dtype`` (floating tensors only), no
    optimizer state. ``load_checkpoint`` reads it as usual (weights are cast back to the model's
    fp32 parameters). Returns ``{"bytes", "params"}`` of the written weights.
    """
    from safetensors.torch import load_file

    if not has_checkpoint(src):
        raise ValueError(f"no checkpoint in {src!r} (needs {', '.join(_FILES)})")
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ValueError(f"export destination must differ from the source, got {dst!r}")
    os.makedirs(dst, exist_ok=True)
    tensors = load_file(os.path.join(src, "model.safetensors"))
    cast = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in tensors.items()}
    _atomic_st(os.path.join(dst, "model.safetensors"), cast)
    for name in ("config.json", "norm_stats.json", "train_log.jsonl", "tokenizer_log.jsonl",
                 "loss_curve.png"):
        if os.path.isfile(os.path.join(src, name)):
            shutil.copyfile(os.path.join(src, name), os.path.join(dst, name + ".tmp"))
            os.replace(os.path.join(dst, name + ".tmp"), os.path.join(dst, name))
    with open(os.path.join(src, "train_state.json")) as f:
        state = json.load(f)
    state["exported_dtype"] = str(dtype).replace("torch.", "")
    _atomic_json(os.path.join(dst, "train_state.json"), state)  # written last
    return {"bytes": os.path.getsize(os.path.join(dst, "model.safetensors")),
            "params": int(sum(v.numel() for v in tensors.values()))}
