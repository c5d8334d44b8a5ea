"""Exports of labelled demos: the policy package's npz contract and LeRobotDataset v3.

``export npz``: per manifest episode ``<id>``, in the episode contracts of ``uniwam_policy.data``
(``from_directory`` reads every ``*.npz`` below a folder and takes the stream from each file's
``stream`` key, so one export folder holds both streams):

- ``<id>.manip.npz`` (stream ``manip``): ``frames`` = the manipulation canvas, composed per frame
  from the recorded main view and wrist views by ``uniwam_policy.data.obs_canvas(obs, "manip",
  hw)``, the very function the policy calls on the env's observation at inference (main view on
  top, wrist panels below; ``hw`` = ``canvas_hw``, by default the recorded (height, width)), eef
  (T, 20) in the main camera frame, arm_mask, tracks (T, 4), track_vis (T, 2), state, instruction,
  active (an arm moves at the frame: :func:`.windows.moving_frames`);
- ``<id>.nav.npz`` (stream ``nav``, tasks with the nav stream, i.e. ``mm-*``): ``frames`` = the
  nav camera with the wrist panels below it through ``obs_canvas(obs, "nav", hw, nav_wrists=True)`` (the
  report's nav stream observes the wrist cameras in mobile manipulation; ``nav_wrists`` = True is
  stored), base_pose (T, 3) world, state, bbox (T, 4)
  of the target piece and map_uv (T, 2) of the task's MAP in the nav camera (clipped to [0, 1]),
  bbox_valid / map_uv_valid, instruction. It spans the whole trajectory, like the nav windows of
  :func:`.windows.split_windows`: windows where the base drives are active, those of the
  manipulation phase (base parked) idle, and the sampler weights them so;
- ``<id>.windows.json``: the windows of both streams (:func:`.windows.split_windows`, horizon 16,
  stride 1).

Both npz files carry ``success`` (0-d bool, the manifest row's): failed demos are exported too,
flagged. After the export, files of those three names whose ``<id>`` is no longer in the manifest
(an episode dropped by a re-record) are deleted, with a warning that counts them; so is a bare
``<id>.npz`` beside such a stale ``<id>.windows.json`` (the pair the single-stream exporter wrote).
Other files in the folder, a bare ``<id>.npz`` without its windows.json among them, are never
touched.

A ``<id>.npz`` left by the exporter before the two-stream names is deleted (it would be read as a
duplicate). Episodes recorded before wrist cameras (format 1) are refused with the advice to
rerun ``demos`` (see :mod:`.demos`); labels must belong to the current recording (sha256).

``export lerobot``: the LeRobotDataset v3 layout::

    meta/info.json  meta/stats.json  meta/tasks.parquet  meta/episodes/chunk-000/file-000.parquet
    data/chunk-000/file-000.parquet              (one row per frame, all episodes)
    videos/observation.images.main/chunk-000/file-000.mp4   (episodes concatenated)
    videos/observation.images.<wrist role>/...  one video feature per wrist camera
    videos/observation.images.nav/...           mobile tasks: the nav camera

Mobile tasks (``mm-*``, episodes with the nav stream) add the nav-stream columns per frame:
``observation.base_pose`` (x, y [m], yaw [rad], world), ``observation.nav_bbox`` (4, normalized
image coordinates of the nav camera), ``observation.nav_map_uv`` (2, likewise) with their
``*_valid`` flags, and ``action.base_delta``: the next frame's base pose in the current base frame
(dx, dy [m], dtheta [rad]; zeros on the last frame). A dataset holds mobile or fixed episodes, not
both. Every parquet column is stored in the dtype its ``meta/info.json`` feature declares.

Parquet needs ``pyarrow`` (not a dependency of uniwam-sim: install it to export).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from .. import se2
from ..errors import UniwamError
from ..fileio import process_map, sha256_file, write_text_atomic
from .windows import WindowRule, moving_frames, split_windows

__all__ = ["ExportError", "Recording", "episode_arrays", "export_lerobot", "export_npz"]

FPS = 15
log = logging.getLogger(__name__)


class ExportError(UniwamError, ValueError):
    pass


def _rows(data_dir: Path) -> list[dict]:
    mf = data_dir / "manifest.jsonl"
    if not mf.exists():
        raise ExportError(f"no manifest.jsonl in {data_dir}")
    return [json.loads(x) for x in mf.read_text().splitlines() if x.strip()]


class Recording:
    """One demo MCAP with its images left encoded; :meth:`image` decodes one frame of one role."""

    def __init__(self, path):
        from ..recording import read_episode
        from .demos import FORMAT

        self.path = Path(path)
        tp = read_episode(self.path, decode_images=False)["topics"]
        self.meta = tp["/episode"][0][1]
        fmt = self.meta.get("format", 1)
        if fmt not in (2, FORMAT):  # format 2 lacks gripper_cmd: exported with the measured opening
            raise ExportError(f"{self.path.name} was recorded in demo format {fmt} (format 1: main camera only, no "
                              f"wrist or nav cameras); this exporter reads formats 2 and {FORMAT}. Rerun `uniwam-sim "
                              f"demos` with the same arguments (it re-records such episodes) and `label-eef`, then export.")
        self.ticks = [m for _, m in tp["/tick"]]
        self.roles = self.meta["roles"]
        self._images = {t.split("/")[2]: [m for _, m in ms] for t, ms in tp.items()
                        if t.startswith("/camera/") and t.endswith("/image")}
        for role in self.view_roles:
            n = len(self._images.get(role, ()))
            if n != len(self.ticks):
                raise ExportError(f"{self.path.name}: camera {role!r} has {n} frames but there are {len(self.ticks)} ticks")

    @property
    def view_roles(self) -> list[str]:
        """Recorded camera roles: main, wrists, then nav (mobile tasks)."""
        return [self.roles["main"], *self.roles["wrists"]] + ([self.roles["nav"]] if self.roles.get("nav") else [])

    def __len__(self) -> int:
        return len(self.ticks)

    def image(self, role: str, t: int) -> np.ndarray:
        from ..recording import _decode_image

        return _decode_image(self._images[role][t])

    def images(self, t: int, roles=None) -> dict[str, np.ndarray]:
        """``{role: image}`` of frame ``t``: the ``obs["images"]`` the env would have returned."""
        return {r: self.image(r, t) for r in (self.view_roles if roles is None else roles)}

    @property
    def nav_wrists(self) -> bool:
        """Whether the nav canvas carries the wrist panels: a mobile recording with wrist cameras
        (mobile manipulation, where the report's nav stream also observes the wrists)."""
        return bool(self.roles.get("nav") and self.roles["wrists"])

    def canvases(self, stream: str, hw: tuple[int, int]) -> np.ndarray:
        """(T, H, W, 3) uint8: ``obs_canvas(obs, stream, hw, nav_wrists=self.nav_wrists)`` of every frame."""
        from uniwam_policy.data import obs_canvas

        roles = [self.roles["main"] if stream == "manip" else self.roles["nav"], *self.roles["wrists"]]
        out = np.empty((len(self), *hw, 3), np.uint8)
        for t in range(len(self)):
            out[t] = obs_canvas({"images": self.images(t, roles)}, stream, hw, nav_wrists=self.nav_wrists)
        return out


def _labels(rec: Recording, sha256: str | None) -> dict:
    stem = rec.path.with_suffix("")
    lab, rep = Path(f"{stem}.labels.npz"), Path(f"{stem}.labels_report.json")
    hint = f"run uniwam-sim label-eef --data {rec.path.parent.parent} first"
    if not lab.exists():
        raise ExportError(f"{rec.path.name} has no labels; {hint}")
    if sha256 is not None:
        r = json.loads(rep.read_text()) if rep.exists() else {}
        if r.get("episode_sha256") != sha256:
            raise ExportError(f"the labels of {rec.path.name} belong to another recording of it; {hint}")
        if r.get("labels_sha256") != sha256_file(lab):  # a label-eef run cut off between labels and report
            raise ExportError(f"{lab.name} is not the labels file its report {rep.name} describes; {hint}")
    with np.load(lab) as z:
        return {"tracks": z["tracks"], "track_vis": z["track_vis"]}


def episode_arrays(path, canvas_hw: tuple[int, int] | None = None, *, sha256: str | None = None,
                   compose: bool = True) -> dict:
    """Per-frame arrays of one labelled episode (labels from ``<stem>.labels.npz``).

    ``frames``: the manipulation canvas at ``canvas_hw`` (H, W; default the recorded size), only
    with ``compose``; ``nav``: the nav-stream episode (tasks with the nav stream; its frames only
    with ``compose``), else None. ``sha256``: the manifest's hash of the MCAP, which the labels
    must have been made from.
    """
    rec = path if isinstance(path, Recording) else Recording(path)
    meta, ticks = rec.meta, rec.ticks
    z = _labels(rec, sha256)
    T = len(ticks)
    if len(z["tracks"]) != T:
        raise ExportError(f"{rec.path.name}: labels have {len(z['tracks'])} frames but the episode {T}; rerun label-eef")
    W, H = meta["image_size"]
    hw = (H, W) if canvas_hw is None else (int(canvas_hw[0]), int(canvas_hw[1]))
    eef = np.array([np.asarray(t["eef_cam"]).reshape(-1) for t in ticks], np.float32)  # (T, 20)
    state = np.array([t["state"] for t in ticks], np.float32)
    base = np.array([t["base_pose"] for t in ticks], np.float32)
    A = len(meta["arms"])
    if all("gripper_cmd" in t for t in ticks):
        # The gripper target is the commanded opening, not the measured one (eef_cam's): on an
        # object the fingers stop at ~0.35 while the command stays 0, and a policy that learned
        # the measured value would command no grip force. Recordings older than the field keep
        # the measured opening.
        cmd = np.array([t["gripper_cmd"] for t in ticks], np.float32)  # (T, A)
        for i in range(A):
            eef[:, 10 * i + 9] = cmd[:, i]
    T_base_eef = np.array([[a["T_base_eef"] for a in t["arms"]] for t in ticks], float)  # (T, A, 4, 4)
    eef_base = T_base_eef[:, :, :3, 3]  # (T, A, 3)
    grip = eef.reshape(T, 2, 10)[:, :A, 9]
    mobile = "nav" in meta["streams"]
    wins = split_windows(base if mobile else None, eef_base, grip, WindowRule(horizon=16, stride=1))
    active = moving_frames(T_base_eef, grip)
    # main camera in the robot root (base) frame, per tick: what a base-frame policy variant
    # (uniwam_policy.variants "eef_base") uses to move its targets in and out of the camera frame
    T_base_cam = np.array([t["T_ref_cam"] for t in ticks], np.float32)  # (T, 4, 4)
    out = {"eef": eef, "arm_mask": np.array([i < A for i in range(2)]), "tracks": z["tracks"], "T_base_cam": T_base_cam,
           "track_vis": z["track_vis"], "state": state, "instruction": meta["instruction"], "active": active,
           "base_pose": base, "meta": meta, "windows": [w.to_dict() for w in wins],
           "phase": np.array([t.get("phase", "") for t in ticks]), "canvas_hw": hw, "nav": None}
    if compose:
        out["frames"] = rec.canvases("manip", hw)
    if mobile and rec.roles.get("nav"):
        lab = [t["nav"] for t in ticks]
        nav = {"stream": "nav", "base_pose": base, "state": state,
               "bbox": np.clip(np.array([x["bbox"] for x in lab], np.float32), 0, 1),
               "bbox_valid": np.array([x["bbox_valid"] for x in lab], bool),
               "map_uv": np.clip(np.array([x["map_uv"] for x in lab], np.float32), 0, 1),
               "map_uv_valid": np.array([x["map_uv_valid"] for x in lab], bool),
               "instruction": meta["instruction"], "nav_wrists": np.array(rec.nav_wrists)}
        if compose:
            nav["frames"] = rec.canvases("nav", hw)
        out["nav"] = nav
    return out


def _save(path: Path, ep: dict) -> None:
    """``save_episode`` through a hidden partial file (``from_directory``'s glob skips dotfiles)."""
    from uniwam_policy.data import save_episode

    tmp = path.with_name(f".{path.stem}.partial.npz")
    save_episode(str(tmp), ep)
    os.replace(tmp, path)


def _export_row(job: tuple[Path, Path, dict, tuple[int, int] | None]) -> list[Path]:
    """(data_dir, out_dir, manifest row, canvas_hw) -> the episode's ``.manip.npz`` (+ ``.nav.npz``);
    writes its ``.windows.json`` too."""
    data_dir, out_dir, row, canvas_hw = job
    if not isinstance(row.get("success"), bool):
        raise ExportError(f"manifest row {row.get('id')!r}: success must be true or false, got {row.get('success')!r}")
    success = np.array(row["success"])  # 0-d bool: failed demos stay distinguishable after export
    a = episode_arrays(data_dir / row["path"], canvas_hw, sha256=row.get("sha256"))
    ep = {k: a[k] for k in ("frames", "eef", "arm_mask", "tracks", "track_vis", "state", "instruction", "active",
                            "T_base_cam")}
    ep["stream"], ep["success"] = "manip", success
    (out_dir / f"{row['id']}.npz").unlink(missing_ok=True)  # the single-stream name of earlier exports
    p = out_dir / f"{row['id']}.manip.npz"
    _save(p, ep)
    paths = [p]
    nav_p = out_dir / f"{row['id']}.nav.npz"
    if a["nav"] is not None:
        _save(nav_p, a["nav"] | {"success": success})
        paths.append(nav_p)
    else:
        nav_p.unlink(missing_ok=True)
    write_text_atomic(out_dir / f"{row['id']}.windows.json", json.dumps(a["windows"]))
    return paths


_OWN_SUFFIXES = (".manip.npz", ".nav.npz", ".windows.json")  # the files _export_row names after an id


def _remove_stale(out_dir: Path, ids: set[str]) -> list[Path]:
    """Delete this exporter's files (``<id>.manip.npz``, ``<id>.nav.npz``, ``<id>.windows.json``) whose
    ``<id>`` is not in ``ids``: episodes dropped from the manifest since an earlier export, which
    ``from_directory`` would otherwise still train on. A bare ``<id>.npz`` goes with a stale
    ``<id>.windows.json``: that pair is what the single-stream exporter wrote. Any other file
    (a bare npz without its windows.json included: it may be a user's) is left alone."""
    stale = []
    for p in sorted(out_dir.iterdir()):
        suffix = next((x for x in _OWN_SUFFIXES if p.name.endswith(x)), None)
        if not suffix or p.name.startswith(".") or not p.is_file() or p.name[: -len(suffix)] in ids:
            continue
        p.unlink()
        stale.append(p)
        bare = out_dir / f"{p.name[: -len(suffix)]}.npz"
        if suffix == ".windows.json" and bare.is_file():
            bare.unlink()
            stale.append(bare)
    return stale


def export_npz(data_dir, out_dir, canvas_hw: tuple[int, int] | None = None, workers: int = 1) -> list[Path]:
    """Write the npz episodes of every manifest row (see the module docstring); returns their
    paths, in manifest order, and removes the files of episodes no longer in the manifest.
    ``workers`` > 1 exports episodes in that many processes (canvas composition and compression
    are CPU-bound, several seconds per mobile episode)."""
    if not isinstance(workers, int) or workers < 1:  # before anything is made
        raise ExportError(f"workers must be an int >= 1; got {workers!r}")
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = _rows(data_dir)
    jobs = [(data_dir, out_dir, row, canvas_hw) for row in rows]
    paths = [p for ps in process_map(_export_row, jobs, workers) for p in ps]
    stale = _remove_stale(out_dir, {r["id"] for r in rows})
    if stale:
        log.warning("export npz: removed %d stale file(s) in %s of episodes no longer in %s: %s", len(stale), out_dir,
                    data_dir / "manifest.jsonl", ", ".join(p.name for p in stale))
    return paths


def _video_key(rec: Recording, role: str) -> str:
    return "observation.images.main" if role == rec.roles["main"] else f"observation.images.{role}"


_NAV_COLS = ("observation.base_pose", "observation.nav_bbox", "observation.nav_bbox_valid", "observation.nav_map_uv",
             "observation.nav_map_uv_valid", "action.base_delta")
_NAV_FLOAT_COLS = ("observation.base_pose", "observation.nav_bbox", "observation.nav_map_uv", "action.base_delta")  # with stats


def _nav_columns(nav: dict) -> dict[str, list]:
    """The nav-stream columns of one mobile episode (``episode_arrays(...)["nav"]``), one entry per
    frame: base pose (x, y [m], yaw [rad], world), bbox / map_uv (normalized image coordinates)
    and their validity (int 0/1), and ``action.base_delta``, the pose of frame t+1 in the base frame
    of frame t (dx, dy [m], dtheta [rad]), zeros on the last frame."""
    pose = np.asarray(nav["base_pose"], np.float32)
    delta = np.zeros_like(pose)
    delta[:-1] = se2.relative(pose[:-1], pose[1:])
    return {"observation.base_pose": list(pose), "observation.nav_bbox": list(np.asarray(nav["bbox"], np.float32)),
            "observation.nav_bbox_valid": [int(v) for v in nav["bbox_valid"]],
            "observation.nav_map_uv": list(np.asarray(nav["map_uv"], np.float32)),
            "observation.nav_map_uv_valid": [int(v) for v in nav["map_uv_valid"]], "action.base_delta": list(delta)}


def export_lerobot(data_dir, out_dir, repo_id: str = "uniwam-sim/demos") -> Path:
    """Write the manifest's labelled episodes to ``out_dir`` as a LeRobotDataset v3 (layout and
    columns in the module docstring); returns ``out_dir``. All episodes must share the cameras,
    image size and kind (mobile or fixed): another raises :class:`ExportError` naming it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:
        raise ExportError("export lerobot writes parquet and needs pyarrow, which is not installed "
                          "(pip install pyarrow); nothing was written") from e
    import imageio.v2 as imageio

    data_dir, out = Path(data_dir), Path(out_dir)
    rows = _rows(data_dir)
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    (out / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
    tasks: dict[str, int] = {}
    cols: dict[str, list] = {k: [] for k in ("observation.state", "action", "observation.eef_tracks", "observation.eef_track_vis",
                                             "timestamp", "frame_index", "episode_index", "index", "task_index")}
    eps = []
    writers: dict[str, object] = {}  # video key -> writer, in the first episode's role order
    keys: list[str] = []
    gidx = 0
    H = W = None
    mobile = None  # the first episode's kind: every episode must be of it
    try:
        for e, row in enumerate(rows):
            rec = Recording(data_dir / row["path"])
            a = episode_arrays(rec, sha256=row.get("sha256"), compose=False)
            T = len(a["eef"])
            if mobile is None:
                mobile = a["nav"] is not None
                if mobile:
                    cols |= {k: [] for k in _NAV_COLS}
            elif (a["nav"] is not None) != mobile:
                kind = ("fixed (no nav stream)", "mobile (nav stream)")
                raise ExportError(f"{row['id']} ({row.get('task')}) is a {kind[not mobile]} episode but the first episode "
                                  f"{rows[0]['id']} ({rows[0].get('task')}) is {kind[mobile]}; a dataset's columns must "
                                  f"be the same in every episode: export mobile and fixed tasks to separate datasets")
            ti = tasks.setdefault(a["instruction"], len(tasks))
            roles = {_video_key(rec, r): r for r in rec.view_roles}
            if not writers:
                W, H = rec.meta["image_size"]
                keys = list(roles)
                for k in keys:
                    vdir = out / "videos" / k / "chunk-000"
                    vdir.mkdir(parents=True, exist_ok=True)
                    writers[k] = imageio.get_writer(vdir / "file-000.mp4", fps=FPS, codec="libx264", quality=7,
                                                    macro_block_size=1)
            elif list(roles) != keys or list(rec.meta["image_size"]) != [W, H]:
                raise ExportError(f"{row['id']}: cameras {list(roles)} at {rec.meta['image_size']} differ from the first "
                                  f"episode's {keys} at {[W, H]}; export one embodiment and image size per dataset")
            for t in range(T):
                for k in keys:
                    writers[k].append_data(rec.image(roles[k], t))
            act = np.concatenate([a["eef"][1:], a["eef"][-1:]])  # action at t = EEF target reached at t+1
            cols["observation.state"] += list(a["state"])
            cols["action"] += list(act)
            cols["observation.eef_tracks"] += list(a["tracks"])
            cols["observation.eef_track_vis"] += list(a["track_vis"].astype(np.int64))
            cols["timestamp"] += list(np.arange(T, dtype=np.float32) / FPS)
            cols["frame_index"] += list(range(T))
            cols["episode_index"] += [e] * T
            cols["index"] += list(range(gidx, gidx + T))
            cols["task_index"] += [ti] * T
            if mobile:
                for k, v in _nav_columns(a["nav"]).items():
                    cols[k] += v
            v0 = gidx / FPS
            ep = {"episode_index": e, "tasks": [a["instruction"]], "length": T, "data/chunk_index": 0, "data/file_index": 0,
                  "dataset_from_index": gidx, "dataset_to_index": gidx + T}
            for k in keys:
                ep |= {f"videos/{k}/chunk_index": 0, f"videos/{k}/file_index": 0, f"videos/{k}/from_timestamp": v0,
                       f"videos/{k}/to_timestamp": v0 + T / FPS}
            eps.append(ep | {"success": bool(row["success"]), "source_id": row["id"]})
            gidx += T
    finally:
        for wr in writers.values():
            wr.close()
    pq.write_table(pa.Table.from_pylist(eps), out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pq.write_table(pa.table({"task_index": list(tasks.values()), "task": list(tasks)}), out / "meta" / "tasks.parquet")
    S = len(cols["observation.state"][0]) if gidx else 0
    video = {"dtype": "video", "shape": [H, W, 3], "names": ["height", "width", "channels"],
             "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"}}
    features = {k: dict(video) for k in keys} | {
        "observation.state": {"dtype": "float32", "shape": [S], "names": None},
        "action": {"dtype": "float32", "shape": [20], "names": None},
        "observation.eef_tracks": {"dtype": "float32", "shape": [4], "names": None},
        "observation.eef_track_vis": {"dtype": "int64", "shape": [2], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    if mobile:
        features |= {
            "observation.base_pose": {"dtype": "float32", "shape": [3], "names": ["x", "y", "yaw"]},
            "observation.nav_bbox": {"dtype": "float32", "shape": [4], "names": ["u0", "v0", "u1", "v1"]},
            "observation.nav_bbox_valid": {"dtype": "int64", "shape": [1], "names": None},
            "observation.nav_map_uv": {"dtype": "float32", "shape": [2], "names": ["u", "v"]},
            "observation.nav_map_uv_valid": {"dtype": "int64", "shape": [1], "names": None},
            "action.base_delta": {"dtype": "float32", "shape": [3], "names": ["dx", "dy", "dtheta"]},
        }
    info = {"codebase_version": "v3.0", "robot_type": rows[0]["embodiment"] if rows else None, "total_episodes": len(eps),
            "total_frames": gidx, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 500, "fps": FPS, "splits": {"train": f"0:{len(eps)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": features,
            "repo_id": repo_id}
    # each column stored in the dtype its feature declares (float32, not the double of a Python float)
    arrow = {"float32": pa.float32(), "int64": pa.int64()}
    table = pa.table({k: pa.array([np.asarray(x).tolist() if np.ndim(x) else x for x in v],
                                  arrow[features[k]["dtype"]] if features[k]["shape"] == [1]
                                  else pa.list_(arrow[features[k]["dtype"]])) for k, v in cols.items()})
    pq.write_table(table, out / "data" / "chunk-000" / "file-000.parquet")
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=1))
    stats = {}
    for k in ("observation.state", "action", "observation.eef_tracks") + (_NAV_FLOAT_COLS if mobile else ()):
        x = np.asarray(cols[k], np.float64)
        stats[k] = {"mean": x.mean(0).tolist(), "std": x.std(0).tolist(), "min": x.min(0).tolist(), "max": x.max(0).tolist(),
                    "count": [len(x)]}
    (out / "meta" / "stats.json").write_text(json.dumps(stats))
    return out
