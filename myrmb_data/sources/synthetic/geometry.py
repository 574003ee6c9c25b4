"""Pinhole cameras and rigid transforms for the synthetic world.

World frame: x along the board (the routing direction), y away from the side camera, z up, metres.
Camera frame: x right, y down, z forward (OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEAR = 0.01  # metres: points closer than this to the camera plane are not drawn


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """World-to-camera rotation for a camera at ``eye`` looking at ``target``."""
    fwd = target - eye
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-8:  # looking straight down or up: pick any right
        right = np.cross(fwd, np.array([0.0, 1.0, 0.0]))
    right = right / np.linalg.norm(right)
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd])


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``cam = R @ world + t``, pixels ``u = f x / z + c``."""

    R: np.ndarray
    t: np.ndarray
    f: float
    size: int = 128

    @classmethod
    def looking_at(cls, eye, target, fov_deg: float, size: int = 128) -> Camera:
        eye, target = np.asarray(eye, float), np.asarray(target, float)
        R = look_at(eye, target)
        f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
        return cls(R=R, t=-R @ eye, f=float(f), size=size)

    @property
    def centre(self) -> float:
        return self.size / 2.0

    def scaled(self, factor: int) -> Camera:
        """The same view rendered at ``factor`` times the resolution (for supersampling)."""
        return Camera(self.R, self.t, self.f * factor, self.size * factor)

    def to_camera(self, pts: np.ndarray) -> np.ndarray:
        return np.asarray(pts, float) @ self.R.T + self.t

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), depths (N,) and a mask of the points in front of the camera and in the image."""
        pc = self.to_camera(np.atleast_2d(pts))
        depth = pc[:, 2]
        safe = np.where(depth > NEAR, depth, np.inf)
        uv = self.f * pc[:, :2] / safe[:, None] + self.centre
        inside = (depth > NEAR) & np.all((uv >= 0) & (uv < self.size), axis=1)
        return uv, depth, inside

    def plane_homography(self, height: float) -> np.ndarray:
        """3x3 map from world (x, y, 1) on the plane z = height to homogeneous pixels."""
        K = np.array([[self.f, 0, self.centre], [0, self.f, self.centre], [0, 0, 1.0]])
        M = np.column_stack([self.R[:, 0], self.R[:, 1], self.R[:, 2] * height + self.t])
        return K @ M


def clip_polygon_near(poly_cam: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Clip a convex polygon in camera coordinates to z >= near (Sutherland-Hodgman, one plane)."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def box_faces(centre: np.ndarray, half: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The six faces (6, 4, 3) and outward normals (6, 3) of an oriented box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners = centre + (signs * half) @ R.T
    # corner index = 4*ix + 2*iy + iz; each face listed counter-clockwise seen from outside
    idx = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    local_n = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], float)
    return corners[idx], local_n @ R.T
