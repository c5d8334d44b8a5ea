"""Policies behind one interface, and ``resolve`` from the strings the CLI accepts.

A policy has ``metadata`` (a dict: ``name``, ``streams``, ``interface`` — "pose", "velocity",
"waypoint" or "primitive" — ``action_horizon``, ``privileged`` when it needs the env's
privileged observation, and ``uses_images: False`` when it never reads ``obs["images"]``, so the
evaluator builds its env without camera observations), ``reset()`` called at every episode start, and
``infer(obs) -> {"nav": chunk, ...}``. The evaluator never knows which policy it drives.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .errors import UniwamError

__all__ = ["CPU_POLICY_MODES", "POLICY_FORMS", "Policy", "PolicyModeError", "ZeroPolicy", "check_policy_mode",
           "resolve"]

POLICY_FORMS = "'expert', 'zero', a checkpoint directory (with config.json), ws://host:port or zmq://host:port"
# uniwam_policy.inference.CPU_MODES, repeated so that checking a mode needs no torch import
CPU_POLICY_MODES = ("eager", "compilefull")


class PolicyModeError(UniwamError, ValueError):
    """A sampler mode that the policy or the device cannot run."""


def _is_checkpoint(spec: str) -> bool:
    return Path(spec).is_dir() and (Path(spec) / "config.json").is_file()


def check_policy_mode(spec: str, mode: str, device: str | None = None) -> None:
    """Raise :class:`PolicyModeError` unless policy ``spec`` can run sampler ``mode`` (on
    ``device``, when given): a mode other than ``"eager"`` needs a checkpoint policy, and one
    outside :data:`CPU_POLICY_MODES` a CUDA device. The mode's name itself is checked where
    the checkpoint is loaded (``uniwam_policy.load_policy``)."""
    if mode == "eager":
        return
    if not _is_checkpoint(spec):
        raise PolicyModeError(f"policy mode {mode!r} applies to checkpoint policies only; policy {spec!r} is none "
                              f"(use mode 'eager')")
    if device is not None and mode not in CPU_POLICY_MODES and not str(device).startswith("cuda"):
        raise PolicyModeError(f"policy mode {mode!r} needs a CUDA device (device={device!r}); on CPU use one of "
                              f"{CPU_POLICY_MODES}")


@runtime_checkable
class Policy(Protocol):
    metadata: dict

    def reset(self) -> None: ...

    def infer(self, obs: dict) -> dict[str, np.ndarray]: ...


class ZeroPolicy:
    """Stand-still baseline: all-zero pose increments (stops after three chunks)."""

    def __init__(self, horizon: int = 32):
        self.metadata = {"name": "zero", "streams": ["nav"], "interface": "pose", "privileged": False,
                         "action_horizon": horizon, "uses_images": False}

    def reset(self) -> None:
        pass

    def infer(self, obs: dict) -> dict[str, np.ndarray]:
        return {"nav": np.zeros((self.metadata["action_horizon"], 3), np.float32)}


def resolve(spec: str, *, task: str = "map-nav", device: str = "cpu", streams: tuple[str, ...] | None = None,
            mode: str = "eager") -> Policy:
    """A policy from a CLI string: ``expert``, ``zero``, a checkpoint dir, ``ws://`` or ``zmq://``.

    ``streams``: the streams the task uses; a checkpoint policy then predicts only those.
    ``mode``: a checkpoint policy's sampler (``uniwam_policy.inference.MODES``); the other
    policies have none, so for them only ``"eager"`` is valid.
    """
    if not isinstance(spec, str) or not spec:
        raise UniwamError(f"policy must be one of {POLICY_FORMS}; got {spec!r}")
    check_policy_mode(spec, mode)
    if spec == "zero":
        return ZeroPolicy()
    if spec == "expert":
        if task != "map-nav":
            raise UniwamError(f"the scripted expert of task {task!r} scripts from its env: build it with "
                              "uniwam_sim.datagen.demos.make_expert(env) (uniwam-sim eval does this)")
        from uniwam_tasks.nav_expert import NavExpert

        return NavExpert()
    if spec.startswith(("ws://", "wss://")):
        from urllib.parse import parse_qs, urlsplit

        from .remote import WebsocketPolicy

        # ws://host:port?timeout=SECONDS bounds each reply (default 30 s).
        parts = urlsplit(spec)
        query = parse_qs(parts.query)
        timeout = float(query.get("timeout", ["30"])[0])
        return WebsocketPolicy(parts._replace(query="").geturl(), timeout_s=timeout)
    if spec.startswith(("zmq://", "tcp://")):
        from .zmq_adapter import ZmqPolicy

        return ZmqPolicy(spec)
    path = Path(spec)
    if _is_checkpoint(spec):
        try:
            from uniwam_policy import load_policy
        except ImportError as e:  # torch is only needed for learned policies
            raise UniwamError(f"loading checkpoint {spec!r} needs the policy package: {e}") from e
        return load_policy(str(path), device=device, streams=list(streams) if streams else None, mode=mode)
    hint = " (a directory without config.json)" if path.is_dir() else ""
    raise UniwamError(f"unknown policy {spec!r}{hint}. Valid forms: {POLICY_FORMS}.")
