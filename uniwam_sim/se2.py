"""Planar rigid transforms. A pose is (x, y, theta) in metres and radians; theta wraps to [-pi, pi).

``compose(a, b)`` applies b in a's frame (a ∘ b); ``relative(a, b)`` is a⁻¹ ∘ b, the pose of b
expressed in a's frame. Both broadcast over leading dimensions: shapes (..., 3).
"""

from __future__ import annotations

import numpy as np

__all__ = ["compose", "relative", "waypoints_to_poses", "wrap_angle"]


def wrap_angle(theta):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, b) -> np.ndarray:
    """a ∘ b: the pose b, given in frame a, expressed in a's parent frame. (..., 3)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def relative(a, b) -> np.ndarray:
    """a⁻¹ ∘ b: pose b expressed in the frame of pose a. (..., 3)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def waypoints_to_poses(waypoints) -> np.ndarray:
    """(H, 2|3) relative waypoints [m] -> (H, 3) relative poses; missing headings [rad] follow
    the path (the direction of each step from the previous waypoint, the chunk start first)."""
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] not in (2, 3):
        raise ValueError(f"waypoints must have shape (H, 2) or (H, 3); got {wp.shape}")
    if wp.shape[1] == 3:
        return wp
    pts = np.vstack([np.zeros((1, 2)), wp])
    d = np.diff(pts, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    # Where a step is too short to define a direction, keep the previous heading.
    prev = 0.0
    for k in range(len(heading)):
        if np.hypot(*d[k]) < 1e-4:
            heading[k] = prev
        prev = heading[k]
    return np.column_stack([wp, heading])
