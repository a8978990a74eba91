"""SE(2) transforms and box geometry shared by the world, builders and rasteriser."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def global_to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global poses (..., 3) in the frame of ``origin`` (3,) = x, y, heading."""
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    c, s = np.cos(origin[2]), np.sin(origin[2])
    dx = poses[..., 0] - origin[0]
    dy = poses[..., 1] - origin[1]
    out = np.empty_like(poses)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = wrap_angle(poses[..., 2] - origin[2])
    return out


def local_to_global(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`global_to_local`: local poses (..., 3) to the global frame."""
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    c, s = np.cos(origin[2]), np.sin(origin[2])
    out = np.empty_like(poses)
    out[..., 0] = origin[0] + c * poses[..., 0] - s * poses[..., 1]
    out[..., 1] = origin[1] + s * poses[..., 0] + c * poses[..., 1]
    out[..., 2] = wrap_angle(poses[..., 2] + origin[2])
    return out


def points_global_to_local(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global points (..., 2) in the frame of ``origin`` (3,)."""
    points = np.asarray(points, dtype=np.float64)
    c, s = np.cos(origin[2]), np.sin(origin[2])
    dx = points[..., 0] - origin[0]
    dy = points[..., 1] - origin[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def points_local_to_global(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`points_global_to_local`."""
    points = np.asarray(points, dtype=np.float64)
    c, s = np.cos(origin[2]), np.sin(origin[2])
    return np.stack(
        [origin[0] + c * points[..., 0] - s * points[..., 1], origin[1] + s * points[..., 0] + c * points[..., 1]],
        axis=-1,
    )


def boxes_to_frame(boxes: np.ndarray, ego_then: np.ndarray, ego_now: np.ndarray) -> np.ndarray:
    """NAVSIM boxes (N, 7) in the ego frame of pose ``ego_then`` (3,) global -> the ego frame of ``ego_now``."""
    if len(boxes) == 0:
        return boxes
    poses = global_to_local(local_to_global(boxes[:, [0, 1, 6]], ego_then), ego_now)
    out = boxes.copy()
    out[:, 0], out[:, 1], out[:, 6] = poses[:, 0], poses[:, 1], poses[:, 2]
    return out


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) of oriented boxes, counter-clockwise from front-left."""
    x, y, heading, length, width = (
        np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, heading, length, width)
    )
    half = np.stack([length / 2.0, width / 2.0], axis=-1)  # (N, 2)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # (4, 2)
    local = signs[None] * half[:, None, :]  # (N, 4, 2)
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    gx = x[:, None] + c * local[..., 0] - s * local[..., 1]
    gy = y[:, None] + s * local[..., 0] + c * local[..., 1]
    return np.stack([gx, gy], axis=-1)
