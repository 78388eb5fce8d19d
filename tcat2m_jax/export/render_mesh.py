"""A still picture of a mesh frame (Pillow): flat-shaded triangles, back to front.

    render_mesh(verts [V, 3], faces [F, 3], path, *, size=(480, 480), yaw_deg=35) -> Path

The camera looks at the mesh's centre from its front-left (`yaw_deg` about +y from +z),
slightly from above, orthographic; each triangle is shaded by the angle of its normal to a light
over the camera's shoulder and drawn in order of depth (painter's algorithm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from tcat2m_jax import fs

__all__ = ["render_mesh"]

_BACKGROUND = (247, 247, 244)
_SKIN = np.array([120.0, 150.0, 200.0])


def render_mesh(verts, faces, path, *, size: tuple[int, int] = (480, 480),
                yaw_deg: float = 35.0) -> Path:
    """Write a `.png` of the mesh (see the module); returns the path."""
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"verts [V, 3] and faces [F, 3] expected, got {verts.shape}, "
                         f"{faces.shape}")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path: expected a .png file name, got {str(path)!r}")
    yaw, pitch = np.radians(yaw_deg), np.radians(-12.0)
    ry = np.array([[np.cos(yaw), 0, -np.sin(yaw)], [0, 1, 0], [np.sin(yaw), 0, np.cos(yaw)]])
    rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)],
                   [0, np.sin(pitch), np.cos(pitch)]])
    cam = (verts - verts.mean(axis=0)) @ (rx @ ry).T  # x right, y up, z towards the camera
    tri = cam[faces]  # [F, 3, 3]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    light = np.array([0.4, 0.5, 0.77])
    shade = 0.35 + 0.65 * np.abs(normal @ light)  # two-sided
    w, h = size
    span = max(np.ptp(cam[:, 0]), np.ptp(cam[:, 1]), 1e-9)
    scale = 0.85 * min(w, h) / span
    xy = np.stack([w / 2 + cam[..., 0] * scale, h / 2 - cam[..., 1] * scale], axis=-1)[faces]
    image = Image.new("RGB", size, _BACKGROUND)
    draw = ImageDraw.Draw(image)
    for f in np.argsort(tri[:, :, 2].mean(axis=1)):  # far (small z) first
        colour = tuple(int(c) for c in np.clip(_SKIN * shade[f], 0, 255))
        draw.polygon([tuple(p) for p in xy[f]], fill=colour)
    with fs.replacing(path) as tmp:
        image.save(tmp, format=Image.registered_extensions().get(path.suffix.lower(), "PNG"))
    return path
