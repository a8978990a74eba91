"""Dense 2-D polylines parameterised by arc length (lane centrelines, routes, tracks)."""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from cophy_agent.geometry import wrap_angle


class Path:
    """A polyline (P, 2) with cumulative arc length; positions and headings by arc length s."""

    def __init__(self, points: np.ndarray):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
            raise ValueError(f"Path needs points of shape (P>=2, 2), got {points.shape}")
        seg = np.diff(points, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], seg_len > 1e-9])
        self.points = points[keep]  # (P, 2)
        seg = np.diff(self.points, axis=0)
        self.s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])  # (P,)
        seg_heading = np.arctan2(seg[:, 1], seg[:, 0])
        # heading at vertices: the unwrapped mean of adjacent segments
        unwrapped = np.unwrap(seg_heading)
        vertex = np.concatenate([[unwrapped[0]], 0.5 * (unwrapped[1:] + unwrapped[:-1]), [unwrapped[-1]]])
        self._heading = vertex  # (P,) unwrapped

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def position(self, s: np.ndarray) -> np.ndarray:
        """Points (..., 2) at arc lengths ``s`` (clamped to the path; extrapolated linearly past the ends)."""
        s = np.asarray(s, dtype=np.float64)
        x = np.interp(s, self.s, self.points[:, 0])
        y = np.interp(s, self.s, self.points[:, 1])
        out = np.stack([x, y], axis=-1)
        # linear extrapolation along the end headings
        before = s < 0.0
        after = s > self.length
        if np.any(before) or np.any(after):
            h0, h1 = self._heading[0], self._heading[-1]
            d0 = np.minimum(s, 0.0)
            d1 = np.maximum(s - self.length, 0.0)
            out = out + np.stack([np.cos(h0) * d0 + np.cos(h1) * d1, np.sin(h0) * d0 + np.sin(h1) * d1], axis=-1)
        return out

    def heading(self, s: np.ndarray) -> np.ndarray:
        """Tangent headings at arc lengths ``s``, wrapped to [-pi, pi)."""
        return wrap_angle(np.interp(np.asarray(s, dtype=np.float64), self.s, self._heading))

    def pose(self, s: np.ndarray) -> np.ndarray:
        """Poses (..., 3) x, y, heading at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        return np.concatenate([self.position(s), self.heading(s)[..., None]], axis=-1)

    def curvature(self, s: np.ndarray, ds: float = 1.0) -> np.ndarray:
        """Signed curvature (1/m, left positive) by central differences of the heading."""
        s = np.asarray(s, dtype=np.float64)
        h0 = np.interp(s - ds, self.s, self._heading)
        h1 = np.interp(s + ds, self.s, self._heading)
        return (h1 - h0) / (2.0 * ds)

    def normal(self, s: np.ndarray) -> np.ndarray:
        """Left unit normals (..., 2)."""
        h = self.heading(s)
        return np.stack([-np.sin(h), np.cos(h)], axis=-1)

    def offset(self, d: float, step: float = 1.0) -> Path:
        """The parallel path at lateral offset ``d`` (left positive)."""
        return self.offset_profile(lambda s: np.full_like(s, d), step)

    def offset_profile(self, d_of_s: Callable[[np.ndarray], np.ndarray], step: float = 1.0) -> Path:
        """A path at a lateral offset that varies with arc length (e.g. a lane change)."""
        s = self.sample_s(step)
        return Path(self.position(s) + d_of_s(s)[:, None] * self.normal(s))

    def sample_s(self, step: float) -> np.ndarray:
        n = max(2, int(np.ceil(self.length / step)) + 1)
        return np.linspace(0.0, self.length, n)

    def sub(self, s0: float, s1: float, step: float = 1.0) -> Path:
        """The piece of the path between arc lengths s0 < s1."""
        if s1 <= s0:
            raise ValueError(f"sub-path needs s0 < s1, got {s0}, {s1}")
        n = max(2, int(np.ceil((s1 - s0) / step)) + 1)
        return Path(self.position(np.linspace(s0, s1, n)))

    def reversed(self) -> Path:
        return Path(self.points[::-1])

    def project(self, point: np.ndarray) -> float:
        """Arc length of the path vertex nearest ``point`` (2,), refined on the adjacent segment."""
        d = np.hypot(self.points[:, 0] - point[0], self.points[:, 1] - point[1])
        i = int(np.argmin(d))
        best_s, best_d = self.s[i], d[i]
        for j in (i - 1, i):
            if 0 <= j < len(self.points) - 1:
                a, b = self.points[j], self.points[j + 1]
                ab = b - a
                t = float(np.clip(np.dot(point - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
                q = a + t * ab
                dq = float(np.hypot(*(point - q)))
                if dq < best_d:
                    best_d, best_s = dq, self.s[j] + t * (self.s[j + 1] - self.s[j])
        return float(best_s)

    @staticmethod
    def concatenate(*paths: Path) -> Path:
        return Path(np.concatenate([p.points for p in paths], axis=0))


def integrate_path(
    x0: float, y0: float, heading0: float, length: float, curvature: Optional[Callable] = None, step: float = 0.5
) -> Path:
    """Integrate a path from a start pose with curvature kappa(s) (1/m, left positive)."""
    n = max(2, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    kappa = np.zeros_like(s) if curvature is None else np.asarray(curvature(s), dtype=np.float64)
    ds = np.diff(s)
    heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    mid = 0.5 * (heading[1:] + heading[:-1])
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    return Path(np.stack([x, y], axis=-1))


def bezier_path(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, step: float = 0.5) -> Path:
    """A cubic Bezier from pose (p0, h0) to pose (p1, h1) with handles 0.55 of the chord length."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    chord = float(np.hypot(*(p1 - p0)))
    k = 0.55 * chord
    c0 = p0 + k * np.array([np.cos(h0), np.sin(h0)])
    c1 = p1 - k * np.array([np.cos(h1), np.sin(h1)])
    n = max(8, int(np.ceil(1.5 * chord / step)))
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * c0 + 3 * (1 - t) * t**2 * c1 + t**3 * p1
    return Path(pts)


def strip_polygon(path: Path, left: float, right: float, step: float = 1.0) -> np.ndarray:
    """Polygon (P, 2) of the strip between lateral offsets ``right`` < ``left`` along ``path``."""
    s = path.sample_s(step)
    pos, nrm = path.position(s), path.normal(s)
    left_edge = pos + left * nrm
    right_edge = pos + right * nrm
    return np.concatenate([right_edge, left_edge[::-1]], axis=0)
