"""Scripted navigation expert: tracks the planned reference path in pose-increment chunks.

It is a policy like any other (``metadata``, ``reset``, ``infer``). Being an expert, it reads the
env's privileged observation: the world base pose, the MAP, and the reference path the task
planned with :func:`uniwam_sim.planning.plan_path` (cubic Bezier, A* corridor when blocked).
Each chunk is the next ``horizon`` samples of the time-parameterized path after the point
nearest the robot, expressed relative to the current base pose. Past the end of the path it
holds the MAP, so the chunks become near zero and the evaluator's stop rule ends the episode.
"""

from __future__ import annotations

import numpy as np

from uniwam_sim import se2
from uniwam_sim.planning import bezier

__all__ = ["NavExpert"]


class NavExpert:
    """Pose-increment chunks along the reference path. ``horizon``: chunk length H."""

    def __init__(self, horizon: int = 32, search_window: int = 45, realign_m: float = 0.04):
        self.horizon = horizon
        self.search_window = search_window
        self.realign_m = realign_m
        self.metadata = {"name": "expert", "streams": ["nav"], "interface": "pose", "privileged": True,
                         "action_horizon": horizon, "uses_images": False}
        self.reset()

    def reset(self) -> None:
        self._progress = 0
        self._path: np.ndarray | None = None
        self._key = None

    def infer(self, obs: dict) -> dict[str, np.ndarray]:
        priv = obs.get("privileged")
        if priv is None:
            raise ValueError("the scripted expert needs privileged observations: make the env with privileged=True")
        pose = np.asarray(priv["base_pose"], np.float64)
        ref = np.asarray(priv["reference_path"], np.float64)
        key = (len(ref), tuple(np.round(ref[0], 6)))
        if key != self._key:  # a new episode's path
            self._path, self._progress, self._key = ref, 0, key
        path = self._path
        lo = self._progress
        hi = min(len(path), lo + self.search_window)
        # Nearest in position and heading: paths may turn in place (repeated positions).
        d = np.hypot(*(path[lo:hi, :2] - pose[:2]).T) + 0.3 * np.abs(se2.wrap_angle(path[lo:hi, 2] - pose[2]))
        self._progress = lo + int(np.argmin(d))
        at_end = self._progress >= len(path) - 1
        err = se2.relative(pose, path[-1])
        if at_end and abs(err[1]) > self.realign_m:
            # Lateral error the diff drive cannot remove in place: back off and re-approach.
            self._path = self._reapproach(pose, path[-1])
            self._progress = 0
            path = self._path
        idx = np.minimum(np.arange(self._progress + 1, self._progress + 1 + self.horizon), len(path) - 1)
        chunk = se2.relative(pose, path[idx])  # (H, 3) relative to the chunk-start pose
        return {"nav": chunk.astype(np.float32)}

    def _reapproach(self, pose, goal, back_m: float = 0.5, step_m: float = 0.03) -> np.ndarray:
        """Reverse ``back_m`` along the goal heading's normal line, then a Bezier to the goal."""
        c, s = np.cos(goal[2]), np.sin(goal[2])
        back = np.array([goal[0] - back_m * c, goal[1] - back_m * s])
        n_rev = max(2, int(np.hypot(*(back - pose[:2])) / step_m))
        rev = np.linspace(pose[:2], back, n_rev)
        rev_poses = np.column_stack([rev, np.full(n_rev, pose[2])])
        ctrl = [back, back + 0.2 * np.array([c, s]), np.array(goal[:2]) - 0.2 * np.array([c, s]), np.array(goal[:2])]
        s_ = np.linspace(0, 1, max(2, int(back_m / step_m)))
        fwd = bezier(*ctrl, s_)
        fwd_poses = np.column_stack([fwd, np.full(len(fwd), goal[2])])
        return np.vstack([rev_poses, fwd_poses])
