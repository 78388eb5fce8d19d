"""Stick-figure rendering of joint sequences to frames, GIF or MP4 (Pillow; no matplotlib).

A perspective camera looks at the figure from its front-left (55 degrees off its facing in
frame 0), slightly from above, and follows the root smoothly over a world-fixed floor grid, so
that walking reads as motion over the floor. The root's floor trajectory is drawn (travelled
part solid), left limbs blue, right limbs red, the spine dark grey. Units are inferred from the
body's bone lengths, so HumanML3D (metres) and KIT-ML (millimetres) render alike.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from tcat2m_jax import fs
from tcat2m_jax.config import check_fps
from tcat2m_jax.export.joints import check_joints

__all__ = ["render_animation", "render_frames", "render_strip"]

# Both skeletons list their chains as right leg, left leg, spine, right arm, left arm.
_RIGHT, _LEFT, _CENTER = (214, 48, 49), (9, 92, 214), (60, 60, 60)
_CHAIN_COLOURS = (_RIGHT, _LEFT, _CENTER, _RIGHT, _LEFT)
_BACKGROUND = (247, 247, 244)
_GRID = (200, 200, 196)
_TRAJECTORY = (240, 150, 30)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World -> camera rotation rows (right, up, forward) for a camera at `eye`."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return np.stack([right, up, fwd])


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) < 2 or window < 2:
        return x
    pad = window // 2
    padded = np.pad(x, ((pad, window - 1 - pad), (0, 0)), mode="edge")
    kernel = np.ones(window) / window
    return np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(x.shape[1])],
                    -1)


MAX_SIZE = 4096  # pixels of a frame's side
MAX_FRAME_BYTES = 4 * 2**30  # all frames of one animation, held in memory before encoding


def render_frames(joints, *, skeleton="humanml3d", size: tuple[int, int] = (480, 480),
                  title: str | None = None) -> np.ndarray:
    """Draw each frame of `joints [T, J, 3]` (y up). Returns uint8 `[T, H, W, 3]`, size = (W, H)."""
    arr, skel = check_joints(joints, skeleton)
    if len(size) != 2 or min(size) < 16 or max(size) > MAX_SIZE:
        raise ValueError(f"size: expected (width, height) in [16, {MAX_SIZE}] pixels, got "
                         f"{size!r}")
    width, height = int(size[0]), int(size[1])
    if len(arr) * width * height * 3 > MAX_FRAME_BYTES:
        raise ValueError(f"size: {len(arr)} frames of {width} x {height} pixels need "
                         f"{len(arr) * width * height * 3 / 2**30:.1f} GiB, at most "
                         f"{MAX_FRAME_BYTES / 2**30:g}; choose a smaller size")
    chains = skel.kinematic_chains
    # Units: leg + spine chain length (pose-independent; 1.58 m for HumanML3D's skeleton).
    size_chains = (chains[0], chains[2])
    body = sum(float(np.median(np.linalg.norm(arr[:, b] - arr[:, a], axis=-1)))
               for c in size_chains for a, b in zip(c[:-1], c[1:], strict=True))
    unit = body / 1.58 if body > 0 else 1.0
    floor = float(arr[..., 1].min())
    root = arr[:, 0]
    # Facing in frame 0 from the hips (across = left hip - right hip; forward = across x up).
    r_hip, l_hip = skel.face_joints[0], skel.face_joints[1]
    across = arr[0, l_hip] - arr[0, r_hip]
    across[1] = 0.0
    if np.linalg.norm(across) < 1e-9:
        across = np.array([1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    forward = np.cross(across, np.array([0.0, 1.0, 0.0]))
    view_dir = np.cos(np.radians(55)) * forward + np.sin(np.radians(55)) * across
    follow = _smooth(root[:, [0, 2]], max(1, int(len(arr) * 0.15)))
    focal = 0.5 * height / np.tan(np.radians(25))
    dist, elev = 3.3 * unit, 0.9 * unit
    frames = np.empty((len(arr), height, width, 3), dtype=np.uint8)
    grid_step = 0.5 * unit
    for t in range(len(arr)):
        target = np.array([follow[t, 0], floor + 0.85 * unit, follow[t, 1]])
        eye = target + dist * view_dir + np.array([0.0, elev, 0.0])
        rot = _look_at(eye, target)

        def project(p: np.ndarray, rot=rot, eye=eye) -> tuple[np.ndarray, np.ndarray]:
            cam = (np.asarray(p) - eye) @ rot.T
            z = np.maximum(cam[..., 2], 1e-6)
            uv = np.stack([width / 2 + focal * cam[..., 0] / z,
                           height / 2 - focal * cam[..., 1] / z], -1)
            return uv, cam[..., 2]

        img = Image.new("RGB", (width, height), _BACKGROUND)
        draw = ImageDraw.Draw(img)
        # World-fixed floor grid around the target.
        n = 8
        cx = np.round(target[0] / grid_step) * grid_step
        cz = np.round(target[2] / grid_step) * grid_step
        ticks = np.arange(-n, n + 1) * grid_step
        for k in ticks:
            for a, b in (((cx + k, cz - n * grid_step), (cx + k, cz + n * grid_step)),
                         ((cx - n * grid_step, cz + k), (cx + n * grid_step, cz + k))):
                seg = np.linspace([a[0], floor, a[1]], [b[0], floor, b[1]], 24)
                uv, z = project(seg)
                pts = [tuple(p) for p, zz in zip(uv, z, strict=True) if zz > 0.2 * unit]
                if len(pts) > 1:
                    draw.line(pts, fill=_GRID, width=1)
        # Root trajectory on the floor: whole path faint, travelled part solid.
        path = np.stack([root[:, 0], np.full(len(root), floor), root[:, 2]], -1)
        uv, z = project(path)
        visible = z > 0.2 * unit
        full = [tuple(p) for p, v in zip(uv, visible, strict=True) if v]
        if len(full) > 1:
            draw.line(full, fill=(246, 214, 170), width=2)
        done = [tuple(p) for p, v in zip(uv[: t + 1], visible[: t + 1], strict=True) if v]
        if len(done) > 1:
            draw.line(done, fill=_TRAJECTORY, width=3)
        # Skeleton: farther chains first.
        uv, z = project(arr[t])
        depth = [float(np.mean(z[list(c)])) for c in chains]
        for ci in np.argsort(depth)[::-1]:
            chain = chains[ci]
            colour = _CHAIN_COLOURS[ci % len(_CHAIN_COLOURS)]
            pts = [tuple(uv[j]) for j in chain]
            draw.line(pts, fill=colour, width=max(2, width // 120), joint="curve")
            for j in chain:
                r = max(2, width // 160)
                draw.ellipse([uv[j][0] - r, uv[j][1] - r, uv[j][0] + r, uv[j][1] + r],
                             fill=colour)
        head = skel.kinematic_chains[2][-1]
        r = max(4, int(focal * 0.09 * unit / max(z[head], 1e-6)))
        draw.ellipse([uv[head][0] - r, uv[head][1] - r, uv[head][0] + r, uv[head][1] + r],
                     outline=_CENTER, width=2)
        label = f"{t + 1}/{len(arr)}" if title is None else f"{title}  [{t + 1}/{len(arr)}]"
        draw.text((8, 8), label, fill=(20, 20, 20))
        frames[t] = np.asarray(img)
    return frames


def render_animation(joints, path, *, fps: float = 20.0, skeleton="humanml3d",
                     title: str | None = None, size: tuple[int, int] = (480, 480)) -> Path:
    """Write `joints [T, J, 3]` as an animated `.gif` (Pillow) or `.mp4` (imageio-ffmpeg).

    Returns the written path. The format follows the suffix; anything else is a ValueError.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"path: expected a .gif or .mp4 file name, got {str(path)!r}")
    fps = check_fps(fps)
    frames = render_frames(joints, skeleton=skeleton, size=size, title=title)
    if suffix == ".gif":
        images = [Image.fromarray(f) for f in frames]
        with fs.replacing(path) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                           duration=max(10, int(round(1000.0 / fps))), loop=0, optimize=False)
    else:
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (the ffmpeg binary)
        except ImportError as e:  # pragma: no cover - depends on the installation
            raise ImportError(
                "writing .mp4 needs the video extra (pip install \"tcat2m-jax[video]\"); "
                "or write a .gif"
            ) from e
        # H.264 wants even sizes; macro_block_size=1 keeps the frame size as given.
        with fs.replacing(path) as tmp, imageio.get_writer(
                tmp, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                macro_block_size=1, pixelformat="yuv420p") as writer:
            for f in frames:
                writer.append_data(f)
    return path


def render_strip(joints, path, *, count: int = 5, skeleton="humanml3d",
                 title: str | None = None, size: tuple[int, int] = (480, 480)) -> Path:
    """Write `count` evenly spaced frames of `joints [T, J, 3]` side by side as one `.png`
    ([H, count W] pixels, first and last frame included): a still of a motion for a page.
    Returns the written path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path: expected a .png file name, got {str(path)!r}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count: expected an integer >= 1, got {count!r}")
    frames = render_frames(joints, skeleton=skeleton, size=size, title=title)
    picked = np.unique(np.linspace(0, len(frames) - 1, count).round().astype(int))
    with fs.replacing(path) as tmp:
        Image.fromarray(np.concatenate([frames[i] for i in picked], axis=1)).save(tmp,
                                                                                format="PNG")
    return path
