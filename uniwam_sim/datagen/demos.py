"""Scripted-expert demonstrations: one MCAP per episode plus ``manifest.jsonl``.

Episode ``i`` of ``--seed S`` uses the reset seed ``SeedSequence([S, i])`` so a run is
deterministic and any episode can be regenerated alone. Reruns skip episodes whose MCAP exists,
whose sha256 matches the manifest row and whose row was recorded with the same settings
(:meth:`DemoConfig.settings`: format, image size and codec, tick cap, range); anything else is
redone (resumable).

MCAP layout ``FORMAT`` 3. Every tick (one frame) carries one image per recorded camera role, all
at the episode's ``image_size`` and in the same codec (JPEG, quality 90, unless ``image_format``
says otherwise) on ``/camera/<role>/image``:

- the main camera (``main`` on fixed robots, ``manip`` on mobile ones: the frame of ``eef_cam``);
- every wrist camera of the embodiment, in the order :data:`WRIST_ROLES` (``wrist_left``,
  ``wrist_right``; ``wrist`` on single-arm robots), so a canvas can be composed exactly as
  ``uniwam_policy.data.obs_canvas(obs, "manip", hw)`` does at inference;
- tasks with the nav stream: the ``nav`` camera, with per-tick navigation labels in ``/tick``.

Other topics:

- ``/episode`` (once): task, embodiment, instruction(s), ``initial_config``, streams, arm names,
  ``roles`` ({"main", "wrists", "nav"}), ``format``, calibration digest, control rate;
- ``/tick`` (every tick): ``t`` tick, ``base_pose`` (3,), ``state`` (S,), ``eef_cam`` (2, 10) (EEF
  pose-10 in the main camera frame; its gripper is the measured opening), ``gripper_cmd`` (n_arms,)
  (the commanded opening: the gripper target the export trains on), ``T_base_flange`` /
  ``T_base_eef`` per arm (4, 4) in the arm's
  base frame, ``T_ref_cam`` (4, 4) main-camera extrinsic, ``phase`` (the expert's phase: "nav"
  while a mobile expert drives, then "manip"); with the nav stream also ``nav``: the labels of
  :func:`uniwam_sim.mapdata.labels.frame_labels` in the nav camera (``map_uv`` normalised,
  ``map_uv_valid``, ``bbox`` (u0, v0, u1, v1) in [0, 1] from the target piece's segmentation,
  ``bbox_valid``, ``quality``); both valid flags are False where the task gives no MAP / target;
- ``/action`` (every chunk): the executed chunk per stream;
- ``/camera/main_seg/image`` (every tick, PNG): gripper segmentation of the main view, value 1 on
  arm 0's hand/finger geoms and 2 on arm 1's (the default Alg. 2 visibility scorer reads it);
- ``/result`` (once, at the end): success and the task's final info.

Format history and resume: format 1 (before wrist cameras) recorded the main camera only, no nav
camera and a ``phase`` that read "manip" for the whole of a mobile episode. Manifest rows carry the
settings; a rerun of ``demos`` treats rows of other settings (format-1 rows have none) like
corrupt files: the episode is recorded again under the same id and seed (overwriting the MCAP) and
its stale ``*.labels.npz`` / ``*.labels_report.json`` are deleted, so ``label-eef`` must run again
before ``export``. Exporting a format-1 episode fails with that advice instead of writing a canvas
without wrist panels. Labels record the sha256 of the MCAP they were made from; ``label-eef``'s
completeness check and ``export`` refuse labels of another recording.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .. import geometry as geo
from ..calibration import T_world_cam, calibration, main_camera_role
from ..evaluate import episode_seed
from ..fileio import sha256_file
from ..recording import EpisodeWriter, read_episode

__all__ = ["FORMAT", "WRIST_ROLES", "DemoConfig", "camera_roles", "episode_seed", "generate", "gripper_geoms",
           "make_expert", "record_episode"]

FORMAT = 3  # MCAP layout version (see the module docstring); 3 added /tick gripper_cmd
WRIST_ROLES = ("wrist_left", "wrist_right", "wrist")  # the panel order of uniwam_policy.data.obs_canvas


@dataclass(frozen=True)
class DemoConfig:
    task: str
    episodes: int
    seed: int = 0
    workers: int = 1
    out: str = "runs/demos"
    success_only: bool = False
    image_size: tuple[int, int] = (384, 320)
    max_attempts: int = 3  # --success-only: attempts per episode index (seeds i, i+N, ...)
    image_format: str = "jpeg"  # camera images: "jpeg" (quality 90) or lossless "png"
    max_ticks: int | None = None  # stop episodes early (smoke runs, tests); None: the task's limit
    range: str | None = None  # mobile tasks: start-distance range "short" | "mid" | "long" (None: any)
    render_quality: str = "fast"  # a uniwam_sim.render.RENDER_QUALITY name ("draft": no anti-aliasing)

    def __post_init__(self):
        from ..metrics import RANGES

        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes=}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers=}")
        if self.image_format not in ("jpeg", "png"):
            raise ValueError(f"image_format must be 'jpeg' or 'png', got {self.image_format!r}")
        if self.max_ticks is not None and self.max_ticks < 1:
            raise ValueError(f"max_ticks must be >= 1 or None, got {self.max_ticks=}")
        if self.range is not None and self.range not in RANGES:
            raise ValueError(f"range must be one of {RANGES} or None, got {self.range!r}")
        from ..errors import check_name
        from ..render import RENDER_QUALITY

        check_name("render quality", self.render_quality, RENDER_QUALITY)

    def settings(self) -> dict:
        """What a manifest row must match to be reused by a rerun (besides its file and seed)."""
        return {"format": FORMAT, "image_size": list(self.image_size), "image_format": self.image_format,
                "max_ticks": self.max_ticks, "range": self.range, "render_quality": self.render_quality}


def make_expert(env):
    """The scripted expert of ``env.task`` (mobile tasks: navigation first)."""
    from uniwam_tasks.experts.manip import ManipExpert, MobileManipExpert

    return MobileManipExpert(env) if "nav" in env.streams else ManipExpert(env)


def gripper_geoms(env) -> list[np.ndarray]:
    """Per arm: geom ids of the hand and fingers (the flange body's subtree)."""
    m = env.model
    out = []
    for arm in env.embodiment.arms:
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, env._name(arm.flange_site))
        root = int(m.site_bodyid[sid])
        bodies = {root}
        for b in range(m.nbody):  # bodies are ordered parents first
            if int(m.body_parentid[b]) in bodies:
                bodies.add(b)
        out.append(np.array([g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]))
    return out


def camera_roles(embodiment, streams) -> dict:
    """Roles a demo records: ``{"main": role, "wrists": [roles], "nav": "nav" | None}``."""
    wrists = [r for r in WRIST_ROLES if r in embodiment.cameras]
    nav = "nav" if "nav" in streams and "nav" in embodiment.cameras else None
    return {"main": main_camera_role(embodiment), "wrists": wrists, "nav": nav}


def _target_geoms(model, target) -> np.ndarray:
    """Geom ids of the target piece (scene geoms are named ``<piece>/<part>``)."""
    if not target:
        return np.zeros(0, np.int64)
    head = f"{target}/"
    return np.array([g for g in range(model.ngeom) if (model.geom(g).name or "").startswith(head)], np.int64)


def _arm_bases(env) -> list[int]:
    """Per arm: the body its first joint hangs from (the arm's native base frame)."""
    m = env.model
    return [int(m.body_parentid[m.jnt_bodyid[m.joint(env._name(a.joints[0])).id]]) for a in env.embodiment.arms]


def record_episode(task_id: str, reset_seed: int, path, *, image_size=(384, 320), env=None, options=None,
                   image_format: str = "jpeg", max_ticks: int | None = None, render_quality: str = "fast") -> dict:
    """Run the expert for one episode and write ``path`` (MCAP). Returns the final info summary.

    ``image_format``: codec of every camera image ("jpeg" or lossless "png"; the gripper
    segmentation is always PNG). ``max_ticks``: end the episode after at most this many ticks,
    the last chunk cut short (smoke runs and tests; the summary's ``ticks`` says where it ended).
    ``render_quality``: a :data:`uniwam_sim.render.RENDER_QUALITY` name, for an env made here.
    """
    from ..mapdata.labels import frame_labels
    from ..registry import _tasks, make

    own = env is None
    if own:
        mobile = _tasks()[task_id]["category"] == "mobile_manipulation"
        env = make(task_id, image_size=tuple(image_size), privileged=mobile, cameras=(),
                   render_quality=render_quality)
    roles = camera_roles(env.embodiment, env.streams)
    main_role, nav_role = roles["main"], roles["nav"]
    # The env's own observation renders only the main camera (the experts read no images); the
    # tick hook renders every recorded role.
    env.roles = (main_role,)
    env._cameras = {main_role: env._name(env.embodiment.cameras[main_role])}
    obs, info = env.reset(seed=reset_seed, options=options)
    expert = make_expert(env)
    expert.reset()
    cal = calibration(env.embodiment, resolution=tuple(image_size))
    grip = gripper_geoms(env)
    bases = _arm_bases(env)
    root = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, env._name(env.embodiment.root_body))
    flange = [mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, env._name(a.flange_site)) for a in env.embodiment.arms]
    eef = [mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, env._name(a.eef_site)) for a in env.embodiment.arms]
    cam = {r: env._name(env.embodiment.cameras[r]) for r in [main_role, *roles["wrists"]] + ([nav_role] if nav_role else [])}
    ep = env.episode
    if nav_role:
        K_nav = cal.camera(nav_role).K_array()
        nav_map = None if ep.get("map") is None else np.asarray(ep["map"], float)
        target = _target_geoms(env.model, ep.get("target"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stale = Path(str(path) + ".tmp")
    if stale.exists():
        stale.unlink()
    meta = {"task": task_id, "embodiment": env.embodiment.name, "policy": "scripted_expert",
            "control_hz": str(1.0 / env.control_dt)}
    phase = {"v": "nav" if "nav" in env.streams else "manip"}
    cap = env.max_ticks if max_ticks is None else min(env.max_ticks, int(max_ticks))

    def body_T(b):
        return geo.make_T(env.data.xmat[b].reshape(3, 3), env.data.xpos[b])

    def site_T(s):
        return geo.make_T(env.data.site_xmat[s].reshape(3, 3), env.data.site_xpos[s])

    with EpisodeWriter(path, metadata=meta) as w:
        w.json("/episode", 0, {
            "task": task_id, "embodiment": env.embodiment.name, "instruction": ep["instruction"],
            "instructions": ep["instructions"], "initial_config": ep["initial_config"], "streams": list(env.streams),
            "arms": [a.name for a in env.embodiment.arms], "main_role": main_role, "roles": roles, "format": FORMAT,
            "calibration_digest": cal.digest(), "calibration": cal.to_dict(), "control_hz": 1.0 / env.control_dt,
            "image_size": list(image_size), "image_format": image_format, "reset_seed": int(reset_seed),
            "render_quality": env.render_quality,
            "map": np.asarray(ep.get("map", np.zeros(3))).tolist(), "target": ep.get("target"),
        })

        def tick(env_):
            t_ns = int(round(env_.ticks * env_.control_dt * 1e9))
            for role, name in cam.items():
                w.image(role, t_ns, env_.renderer.render(env_.data, name), fmt=image_format)
            ids = env_.renderer.segmentation(env_.data, cam[main_role])
            seg = np.zeros(ids.shape, np.uint8)
            for k, g in enumerate(grip):
                seg[np.isin(ids, g)] = k + 1
            w.image("main_seg", t_ns, np.repeat(seg[..., None], 3, axis=2), fmt="png")
            T_w_ref = body_T(root)
            T_ref_cam = geo.invert(T_w_ref) @ env_.T_world_main_cam()
            arms = []
            for b, f, e in zip(bases, flange, eef, strict=True):
                T_bw = geo.invert(body_T(b))
                arms.append({"T_base_flange": (T_bw @ site_T(f)).tolist(), "T_base_eef": (T_bw @ site_T(e)).tolist()})
            msg = {
                "t": env_.ticks, "base_pose": env_.base_pose.tolist(), "state": env_._state().tolist(),
                "eef_cam": env_.arms.eef_pose_cam(env_.T_world_main_cam()).tolist(), "arms": arms,
                "gripper_cmd": env_.arms.gripper_command().tolist(),
                "T_ref_cam": T_ref_cam.tolist(), "phase": phase["v"],
            }
            if nav_role:
                mask = np.isin(env_.renderer.segmentation(env_.data, cam[nav_role]), target)
                lab = frame_labels(np.zeros(3) if nav_map is None else nav_map, K_nav,
                                   T_world_cam(env_.model, env_.data, cam[nav_role]), mask)
                if nav_map is None:
                    lab["map_uv_valid"] = lab["quality"]["map_in_view"] = False
                msg["nav"] = lab
            w.json("/tick", t_ns, msg)

        tick(env)
        env.tick_hooks.append(tick)
        try:
            while env.ticks < cap:
                action = expert.infer(obs)
                if max_ticks is not None:  # the last chunk runs only up to the cap
                    action = {k: np.asarray(v)[: cap - env.ticks] for k, v in action.items()}
                ph = getattr(expert, "phase", None)  # the mobile expert's nav -> manip switch
                phase["v"] = ph if ph in ("nav", "manip") else ("manip" if "manip" in action else "nav")
                w.json("/action", int(round(env.ticks * env.control_dt * 1e9)),
                       {k: np.asarray(v).tolist() for k, v in action.items()})
                obs, _, _, trunc, info = env.step(action)
                if expert.done or trunc:
                    break
        finally:
            env.tick_hooks.remove(tick)
        summary = {"success": bool(info["success"]), "ticks": env.ticks}
        for k in ("pos_error_m", "head_error_rad", "e_pos_at_stop", "e_head_at_stop", "props_placed", "particles_in",
                  "slots_filled", "tubes_inserted", "stages"):
            if k in info:
                summary[k] = info[k]
        w.json("/result", int(round(env.ticks * env.control_dt * 1e9)) + 1, summary)
    if own:
        env.close()
    return summary


# settings that manifest rows written before the setting existed were recorded with
_ROW_DEFAULTS = {"render_quality": "fast"}


def _same_settings(row: dict, cfg: DemoConfig) -> bool:
    """The manifest row was recorded with ``cfg.settings()``."""
    return all(row.get(k, _ROW_DEFAULTS.get(k)) == v for k, v in cfg.settings().items())


def _valid(row: dict, out: Path, cfg: DemoConfig) -> bool:
    """The row's episode is current: recorded with ``cfg.settings()`` (format, image size and
    codec, tick cap, range, render quality), file present, sha256 and summary intact."""
    if not _same_settings(row, cfg):
        return False
    p = out / row["path"]
    if not p.exists() or sha256_file(p) != row["sha256"]:
        return False
    try:
        read_episode(p, topics=["/result"], decode_images=False)
    except ValueError:
        return False
    return True


def _read_manifest(out: Path) -> dict[str, dict]:
    rows = {}
    mf = out / "manifest.jsonl"
    if mf.exists():
        for line in mf.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[r["id"]] = r
    return rows


def _one(args) -> dict:
    cfg, index = args
    out = Path(cfg.out)
    ep_id = f"{cfg.task}_{cfg.seed}_{index:05d}"
    rel = f"episodes/{ep_id}.mcap"
    attempts = cfg.max_attempts if cfg.success_only else 1
    _drop_labels(out / rel)  # labels of an earlier recording of this id no longer apply
    summary = {}
    for a in range(attempts):
        rs = episode_seed(cfg.seed, index + a * cfg.episodes)
        summary = record_episode(cfg.task, rs, out / rel, image_size=cfg.image_size, image_format=cfg.image_format,
                                 max_ticks=cfg.max_ticks, options={"range": cfg.range} if cfg.range else None,
                                 render_quality=cfg.render_quality)
        if summary["success"] or not cfg.success_only:
            break
    if cfg.success_only and not summary["success"]:
        (out / rel).unlink(missing_ok=True)
        return {"id": ep_id, "path": None, "success": False, "dropped": True}
    from ..registry import _tasks

    emb = _tasks()[cfg.task]["embodiments"][0]
    return {"id": ep_id, "path": rel, "sha256": sha256_file(out / rel), "success": summary["success"], "embodiment": emb,
            "task": cfg.task, "reset_seed": rs, "ticks": summary["ticks"]} | cfg.settings()


def _drop_labels(mcap: Path) -> None:
    stem = mcap.with_suffix("")
    for suffix in (".labels.npz", ".labels_report.json"):
        Path(f"{stem}{suffix}").unlink(missing_ok=True)


def generate(cfg: DemoConfig, progress: bool = True) -> list[dict]:
    """Generate (or finish) the demos of ``cfg``; returns the manifest rows in index order."""
    from ..errors import check_name
    from ..registry import task_ids, task_streams

    check_name("task", cfg.task, task_ids())
    if cfg.range is not None and "nav" not in task_streams(cfg.task):
        raise ValueError(f"range applies to mobile tasks (with a navigation part); {cfg.task!r} has none")
    out = Path(cfg.out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    have = _read_manifest(out)
    todo = []
    for i in range(cfg.episodes):
        ep_id = f"{cfg.task}_{cfg.seed}_{i:05d}"
        r = have.get(ep_id)
        if r is not None and (r.get("dropped") or _valid(r, out, cfg)):
            continue
        todo.append(i)
    from tqdm import tqdm

    bar = tqdm(total=cfg.episodes, initial=cfg.episodes - len(todo), desc=f"demos {cfg.task}", disable=not progress)
    jobs = [(cfg, i) for i in todo]
    if cfg.workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Pool(min(cfg.workers, len(jobs))) as pool:
            for row in pool.imap_unordered(_one, jobs):
                have[row["id"]] = row
                bar.update(1)
                _write_manifest(out, have)
    else:
        for job in jobs:
            row = _one(job)
            have[row["id"]] = row
            bar.update(1)
            _write_manifest(out, have)
    bar.close()
    _write_manifest(out, have)
    return [r for _, r in sorted(have.items())]


def _write_manifest(out: Path, rows: dict) -> None:
    tmp = out / "manifest.jsonl.tmp"
    with open(tmp, "w") as f:
        for _, r in sorted(rows.items()):
            if r.get("dropped"):
                continue
            f.write(json.dumps(r) + "\n")
    os.replace(tmp, out / "manifest.jsonl")
