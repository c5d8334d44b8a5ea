"""Per-episode MCAP recording from inside the env loop (``--record``).

Every tick writes each camera as ``foxglove.CompressedImage`` and the world->base and
base->camera transforms as ``foxglove.FrameTransform``; each executed chunk goes to the JSON
channel ``/action`` and per-tick labels (base pose, MAP, errors) to ``/labels``. The file is
written under a temporary name and renamed when the episode ends (:meth:`close`); an episode that
raises is :meth:`abandon`-ed instead: only ``<name>.mcap.tmp`` is left, for
:func:`.recording.recover`, so a final name always holds a whole episode (see :mod:`.recording`).
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np

from .recording import EpisodeWriter

__all__ = ["EpisodeRecorderHook"]


class EpisodeRecorderHook:
    def __init__(self, path: Path, env, policy):
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"task": env.task.name, "embodiment": env.embodiment.name,
                "policy": str(policy.metadata.get("name")), "control_hz": str(1.0 / env.control_dt)}
        stale = Path(str(path) + ".tmp")
        if stale.exists():  # a killed earlier run of the same episode: start over
            stale.unlink()
        self.writer = EpisodeWriter(path, metadata=meta)
        self._meta_written = False
        self._last_action_id = None

    def __call__(self, env) -> None:
        w = self.writer
        t_ns = int(round(env.ticks * env.control_dt * 1e9))
        if not self._meta_written:
            w.json("/episode", t_ns, {k: env.episode[k] for k in ("target", "category", "instruction", "instructions",
                                                                   "initial_config", "start_distance", "range")}
                   | {"map": env.episode["map"].tolist()})
            self._meta_written = True
        d, m = env.data, env.model
        pose = env.base_pose
        w.transform("world", "base", t_ns, [pose[0], pose[1], 0.0], [np.cos(pose[2] / 2), 0, 0, np.sin(pose[2] / 2)])
        base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, env._name(env.embodiment.root_body))
        R_wb = d.xmat[base_id].reshape(3, 3)
        p_wb = d.xpos[base_id]
        images = env.render_images()
        for role, img in images.items():
            cid = env.renderer.camera_id(env._cameras[role])
            R_wc = d.cam_xmat[cid].reshape(3, 3)
            q = np.empty(4)
            R_bc = R_wb.T @ R_wc  # MuJoCo camera frame (looks along -z, y up)
            mujoco.mju_mat2Quat(q, R_bc.ravel())
            w.transform("base", role, t_ns, R_wb.T @ (d.cam_xpos[cid] - p_wb), q)
            w.image(role, t_ns, img)
        last = getattr(env, "last_action", None)
        if last is not None and id(last) != self._last_action_id:
            self._last_action_id = id(last)
            w.json("/action", t_ns, {k: np.asarray(v).tolist() for k, v in last.items() if k != "aux"}
                   | {"interface": env.nav_interface})
        info = env.task.info(env, pose)
        w.json("/labels", t_ns, json.loads(json.dumps({"base_pose": pose.tolist(), "map": info["map"].tolist(),
                                                       "pos_error_m": info["pos_error_m"],
                                                       "head_error_rad": info["head_error_rad"]})))

    def close(self) -> None:
        """The episode ended: finish the file and rename it to its final name."""
        self.writer.close()

    def abandon(self) -> None:
        """The episode raised: keep the partial recording as ``.tmp`` only (never the final name)."""
        self.writer.abandon()
