"""Checkpoints without pickle: safetensors for tensors, JSON for everything else.

A checkpoint directory holds::

    model.safetensors      UniWAM weights ("model.*") and frozen tokenizer ("tokenizer.*")
    config.json            UniWAMConfig.to_dict()
    norm_stats.json        q01/q99 per stream and for the state
    train_state.json       {"step", "seed", "preset", "tokenizer_trained", ...}
    optimizer.safetensors  AdamW moments (optional; for resume)
    optimizer.json         AdamW param groups (optional)
"""

from __future__ import annotations

import json
import os

import torch

from .config import UniWAMConfig
from .data import NormStats
from .model import UniWAM
from .tokenizer import build_tokenizer

__all__ = ["save_checkpoint", "load_checkpoint", "load_tokenizer", "has_checkpoint",
           "export_checkpoint"]

_FILES = ("model.safetensors", "config.json", "norm_stats.json", "train_state.json")


def has_checkpoint(path: str) -> bool:
    return all(os.path.isfile(os.path.join(path, f)) for f in _FILES)


def _atomic_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


def _atomic_st(path: str, tensors: dict) -> None:
    from safetensors.torch import save_file

    tmp = path + ".tmp"
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp)
    os.replace(tmp, path)


def save_checkpoint(path: str, model: UniWAM, tokenizer: torch.nn.Module, cfg: UniWAMConfig,
                    stats: NormStats, train_state: dict,
                    optimizer: torch.optim.Optimizer | None = None) -> None:
    os.makedirs(path, exist_ok=True)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"tokenizer.{k}": v for k, v in tokenizer.state_dict().items()})
    _atomic_st(os.path.join(path, "model.safetensors"), tensors)
    _atomic_json(os.path.join(path, "config.json"), cfg.to_dict())
    _atomic_json(os.path.join(path, "norm_stats.json"), stats.to_json())
    if optimizer is not None:
        sd = optimizer.state_dict()
        ot = {}
        for idx, st in sd["state"].items():
            for k, v in st.items():
                ot[f"{idx}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
        if ot:
            _atomic_st(os.path.join(path, "optimizer.safetensors"), ot)
        groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()}
                  for g in sd["param_groups"]]
        _atomic_json(os.path.join(path, "optimizer.json"), {"param_groups": groups})
    _atomic_json(os.path.join(path, "train_state.json"), train_state)  # written last


def load_checkpoint(path: str, device: str | torch.device = "cpu",
                    optimizer: torch.optim.Optimizer | None = None):
    """-> (model, tokenizer, cfg, stats, train_state). Loads no pickle.

    With ``optimizer`` (built over ``model.parameters()``), its state is restored in place.
    """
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
    import shutil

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
