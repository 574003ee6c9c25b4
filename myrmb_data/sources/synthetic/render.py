"""A small painter's-algorithm rasteriser on OpenCV: a textured floor plane, shaded boxes and tubes.

Each view is drawn at ``SUPERSAMPLE`` times the output size with anti-aliased polygons and lines and
reduced with area averaging, which gives clean, alias-free 128x128 images.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from myrmb_data.core.seeding import rng as make_rng
from myrmb_data.sources.synthetic.geometry import NEAR, Camera, box_faces, clip_polygon_near

SUPERSAMPLE = 2
_SHIFT = 4  # sub-pixel bits for OpenCV drawing
_SCALE = 1 << _SHIFT

# The floor texture covers this world rectangle (metres); the board lies at x in [0, 0.6], y in [0, 0.32].
TEX_X0, TEX_Y0, TEX_RES = -0.5, -0.45, 0.0015
TEX_W, TEX_H = 1067, 867
BOARD_X, BOARD_Y = (0.0, 0.6), (0.0, 0.32)
N_TEXTURES = 8


@dataclass(frozen=True)
class Box:
    centre: np.ndarray
    half: np.ndarray
    R: np.ndarray
    colour: tuple[float, float, float]  # RGB in [0, 1]


@dataclass(frozen=True)
class Tube:
    points: np.ndarray  # (N, 3)
    radius: float
    colour: tuple[float, float, float]


@dataclass(frozen=True)
class Lighting:
    direction: np.ndarray  # unit vector towards the light
    ambient: float
    tint: np.ndarray  # (3,) RGB gain
    wall: tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    height: float  # the floor (board surface) is the plane z = height
    texture: int
    texture_offset: tuple[float, float]
    lighting: Lighting
    boxes: list[Box] = field(default_factory=list)
    tubes: list[Tube] = field(default_factory=list)
    shadow: np.ndarray | None = None  # (K, 2) world xy polygon of a soft shadow on the floor


@lru_cache(maxsize=N_TEXTURES)
def floor_texture(index: int) -> np.ndarray:
    """Texture ``index`` of a fixed bank: a wood-grain table with a pegboard; RGB uint8 (TEX_H, TEX_W, 3).

    The bank does not depend on the dataset seed; episodes vary it by colour, lighting and offset.
    """
    r = make_rng(0, "floor-texture", index)
    h, w = TEX_H, TEX_W
    # Wood grain: low-frequency noise stretched along x, turned into rings.
    coarse = r.normal(size=(h // 24 + 2, w // 96 + 2)).astype(np.float32)
    grain = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(
        r.normal(size=(h // 3, w // 12)).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR
    )
    rings = 0.5 + 0.5 * np.sin(6.0 * grain + 0.6 * fine)
    wood = np.array([[0.55, 0.38, 0.22], [0.70, 0.55, 0.38], [0.45, 0.42, 0.40], [0.80, 0.78, 0.74]])[
        index % 4
    ]
    table = wood[None, None, :] * (0.82 + 0.18 * rings[..., None])
    tex = (np.clip(table, 0, 1) * 255).astype(np.uint8)
    # Pegboard.
    board = np.array([[0.85, 0.85, 0.82], [0.20, 0.22, 0.25], [0.78, 0.70, 0.55], [0.30, 0.45, 0.60]])[
        (index // 2) % 4
    ]
    j0, j1 = int((BOARD_X[0] - TEX_X0) / TEX_RES), int((BOARD_X[1] - TEX_X0) / TEX_RES)
    i0, i1 = int((BOARD_Y[0] - TEX_Y0) / TEX_RES), int((BOARD_Y[1] - TEX_Y0) / TEX_RES)
    tex[i0:i1, j0:j1] = (board * 255).astype(np.uint8)
    hole = tuple(int(c) for c in (board * 0.45 * 255))
    step = 0.025 / TEX_RES
    for i in np.arange(i0 + step / 2, i1, step):
        for j in np.arange(j0 + step / 2, j1, step):
            cv2.circle(tex, (int(j * 16), int(i * 16)), int(0.003 / TEX_RES * 16), hole, -1, cv2.LINE_AA, 4)
    edge = tuple(int(c) for c in (board * 0.6 * 255))
    cv2.rectangle(tex, (j0, i0), (j1, i1), edge, 3, cv2.LINE_AA)
    return tex


def _shade(colour, normal, light: Lighting) -> tuple[float, float, float]:
    lam = max(0.0, float(np.dot(normal, light.direction)))
    k = light.ambient + (1.0 - light.ambient) * lam
    return tuple(float(min(255.0, 255.0 * c * k)) for c in colour)


def _draw_floor(scene: Scene, cam: Camera) -> np.ndarray:
    s = cam.size
    light = scene.lighting
    dx, dy = scene.texture_offset
    A = np.array([[TEX_RES, 0, TEX_X0 + dx], [0, TEX_RES, TEX_Y0 + dy], [0, 0, 1.0]])
    H = cam.plane_homography(scene.height) @ A
    floor_k = light.ambient + (1 - light.ambient) * max(0.0, float(light.direction[2]))
    far = tuple(float(c) * 0.6 * 255 for c in light.wall)
    img = cv2.warpPerspective(
        floor_texture(scene.texture),
        H,
        (s, s),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=far,
    ).astype(np.float32)
    img *= floor_k
    if scene.shadow is not None:
        uv = cv2.perspectiveTransform(
            scene.shadow[None].astype(np.float64), cam.plane_homography(scene.height)
        )[0]
        mask = np.zeros((s, s), np.float32)
        cv2.fillPoly(mask, [np.round(uv * _SCALE).astype(np.int32)], 1.0, cv2.LINE_AA, _SHIFT)
        k = max(3, (s // 24) | 1)
        mask = cv2.GaussianBlur(mask, (k, k), 0)
        img *= (1.0 - 0.45 * mask)[..., None]
    # Pixels whose viewing ray does not go down to the floor see the wall.
    Kinv_rows = np.linalg.inv(np.array([[cam.f, 0, cam.centre], [0, cam.f, cam.centre], [0, 0, 1.0]]))
    w = cam.R[:, 2] @ Kinv_rows  # ray z component as a linear function of (u, v, 1)
    u = np.arange(s, dtype=np.float32)
    ray_z = w[0] * u[None, :] + w[1] * u[:, None] + w[2]
    wall = ray_z > -1e-3
    if wall.any():
        img[wall] = np.array(light.wall, np.float32) * 255 * light.ambient * 1.2
    return img


def _to_uint8(x: np.ndarray) -> np.ndarray:
    np.clip(x, 0, 255, out=x)
    return np.rint(x, out=x).astype(np.uint8)


def render(scene: Scene, camera: Camera) -> np.ndarray:
    """Render ``scene`` through ``camera``: RGB uint8 of shape (size, size, 3)."""
    cam = camera.scaled(SUPERSAMPLE)
    # OpenCV anti-aliases only on 8-bit images, so objects are drawn on uint8.
    img = _to_uint8(_draw_floor(scene, cam))
    eye = -cam.R.T @ cam.t
    items: list[tuple[float, str, object, tuple]] = []
    for box in scene.boxes:
        faces, normals = box_faces(box.centre, box.half, box.R)
        for face, n in zip(faces, normals):
            if np.dot(n, face.mean(axis=0) - eye) >= 0:  # back face
                continue
            pc = clip_polygon_near(cam.to_camera(face))
            if len(pc) < 3:
                continue
            items.append((float(pc[:, 2].mean()), "poly", pc, _shade(box.colour, n, scene.lighting)))
    for tube in scene.tubes:
        pc = cam.to_camera(tube.points)
        body = _shade(tube.colour, scene.lighting.direction, scene.lighting)
        body = tuple(0.8 * c for c in body)
        high = tuple(min(255.0, c * 1.35 + 20) for c in body)
        for start in range(0, len(pc) - 1, 4):
            seg = pc[start : start + 5]
            keep = seg[:, 2] > NEAR
            if keep.sum() < 2:
                continue
            items.append((float(seg[keep, 2].mean()), "tube", seg[keep], (tube.radius, body, high)))
    items.sort(key=lambda it: -it[0])
    f, c = cam.f, cam.centre
    for _, kind, pc, style in items:
        uv = f * pc[:, :2] / pc[:, 2:3] + c
        if np.abs(uv).max() > 1e5:  # degenerate, far outside the view
            continue
        pts = np.round(uv * _SCALE).astype(np.int32)
        if kind == "poly":
            cv2.fillPoly(img, [pts], style, cv2.LINE_AA, _SHIFT)
        else:
            radius, body, high = style
            depth = float(pc[:, 2].mean())
            width = max(1, int(round(2 * radius * f / depth)))
            cv2.polylines(img, [pts], False, body, width, cv2.LINE_AA, _SHIFT)
            cv2.polylines(img, [pts], False, high, max(1, int(round(0.35 * width))), cv2.LINE_AA, _SHIFT)
    lit = img.astype(np.float32) * scene.lighting.tint[None, None, :].astype(np.float32)
    small = cv2.resize(lit, (camera.size, camera.size), interpolation=cv2.INTER_AREA)
    return _to_uint8(small)
