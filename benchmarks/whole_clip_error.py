"""Where a tokenizer loses accuracy on whole clips: the KCB's windows and the root's channels.

Run: `python benchmarks/whole_clip_error.py --run RUN --data D [--split val] [--clips 200]
[--out JSON] [--smoke]`.

The tokenizer trains on `data.window_size`-frame windows; evaluation and generation decode whole
clips (up to 196 frames). For each of the split's first `--clips` clips, at its own length (cut
to a multiple of 4), it measures the reconstruction's MPJPE in mm, root-aligned per frame and
global (with the root trajectory), for these decodings of the same codes:

- `windowed`: the KCB on overlapping training-length windows (`vq.kcb_windowed`, the default);
- `kcb_whole`: the KCB on the whole clip at once (`vq.kcb_windowed=False`);
- `gt_rotation` / `gt_velocity` / `gt_root`: `windowed` with the ground truth's root rotation
  velocity (channel 0), root linear velocity (1:3) or both (0:3) put back: how much of the global
  error is the integrated root (the recovered trajectory sums these channels over time);
- `joint_heading`: `windowed` with channel 0 replaced by the heading change the decoded joints
  imply (`heading_from_joints`): whether the pose channels carry the heading better than the
  rotation-velocity channel does.

Also each clip's heading error at its last frame (degrees, the summed rotation-velocity error)
and the global error per action. `--smoke` (CI) needs no trained run: an untrained tiny
tokenizer on a small fresh synthetic split.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import _common
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax import fs
from tcat2m_jax.config import load_config
from tcat2m_jax.data.dataset import MotionDataset
from tcat2m_jax.data.synthetic import write_synthetic_dataset
from tcat2m_jax.motion import feature_slices, recover_from_ric
from tcat2m_jax.nn.build import build_tokenizer
from tcat2m_jax.ops.losses import ROOT_VELOCITY
from tcat2m_jax.ops.quantize import codes_to_latent
from tcat2m_jax.store.run_dir import load_vq, load_vq_config

# Decodings with ground-truth root channels put back: name -> feature channels.
ROOT_CHANNELS = {"gt_rotation": slice(0, 1), "gt_velocity": slice(1, 3),
                 "gt_root": ROOT_VELOCITY}


def decodings(model, books, x: np.ndarray) -> dict[str, np.ndarray]:
    """x [T, F] normalised with the tokenizer's stats -> {name: reconstruction [T, F], same
    space}: the codes of the whole clip through the decoder, then the KCB windowed and whole."""
    return {k: np.asarray(v[0]) for k, v in _decodings(model, books, jnp.asarray(x)[None]).items()}


@nnx.jit
def _decodings(model, books, x):
    codes = model.tokenize(x, books)
    decoded = model.decoder(codes_to_latent(codes, books))
    out = {"windowed": model.refine(decoded)}
    if model.kcb is not None:
        out["kcb_whole"] = model.kcb.refine_whole(decoded, model.mean[...], model.std[...])
    return out


def heading_from_joints(features: np.ndarray, joints_num: int) -> np.ndarray:
    """features [T, F] (raw, HumanML3D layout) -> channel 0 [T - 1] as the joints imply it.

    HumanML3D stores ric_t = R_t (p_t - r_t) and the local velocities v_t = R_t (p_(t+1) - p_t),
    R_t the heading at frame t, so ric_t + (v_t - v_t(root)) = R_t R_(t+1)^-1 ric_(t+1): on the
    ground plane a rotation by the heading change, found by a 2-D Procrustes fit over the joints.
    Channel 0 is half that angle (the root quaternion's half angle)."""
    s = feature_slices(joints_num)
    ric = features[:, s["ric"]].reshape(-1, joints_num - 1, 3)[..., [0, 2]]
    vel = features[:, s["vel"]].reshape(-1, joints_num, 3)[..., [0, 2]]
    a = ric[:-1] + (vel[:-1, 1:] - vel[:-1, :1])        # [T-1, J-1, 2]
    b = ric[1:]
    cross = (b[..., 0] * a[..., 1] - b[..., 1] * a[..., 0]).sum(-1)
    dot = (b * a).sum((-1, -2))
    return 0.5 * np.arctan2(cross, dot)


def errors_mm(joints: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(root-aligned, global) MPJPE in mm of joints [T, J, 3] against gt [T, J, 3], in float64
    (the protocol's `metrics.mpjpe` is the root-aligned one in float32)."""
    aligned = (joints - joints[:, :1]) - (gt - gt[:, :1])
    return (1000 * float(np.linalg.norm(aligned, axis=-1).mean()),
            1000 * float(np.linalg.norm(joints - gt, axis=-1).mean()))


def measure(model, books, dataset: MotionDataset, *, clips: int, joints_num: int) -> dict:
    mean = np.asarray(model.mean[...], np.float32)
    std = np.asarray(model.std[...], np.float32)
    rows = []
    for clip in dataset.clips[:clips]:
        n = clip.length // 4 * 4
        raw = (clip.motion[:n] * dataset.std + dataset.mean).astype(np.float32)       # [T, F]
        recon = {k: v * std + mean for k, v in decodings(model, books, (raw - mean) / std).items()}
        for name, channels in ROOT_CHANNELS.items():
            fixed = recon["windowed"].copy()
            fixed[:, channels] = raw[:, channels]
            recon[name] = fixed
        recon["joint_heading"] = recon["windowed"].copy()
        recon["joint_heading"][:-1, 0] = heading_from_joints(recon["windowed"], joints_num)
        gt = np.asarray(recover_from_ric(jnp.asarray(raw), joints_num))
        row = {"id": clip.id, "category": clip.category, "frames": n,
               "heading_deg": float(np.degrees(np.sum(recon["windowed"][:, 0] - raw[:, 0])))}
        for name, features in recon.items():
            joints = np.asarray(recover_from_ric(jnp.asarray(features), joints_num))
            row[f"{name}_aligned_mm"], row[f"{name}_global_mm"] = errors_mm(joints, gt)
        rows.append(row)
    names = [k for k in rows[0] if k.endswith("_mm")]
    summary = {k: float(np.mean([r[k] for r in rows])) for k in names}
    summary["heading_deg_abs_median"] = float(np.median([abs(r["heading_deg"]) for r in rows]))
    summary["heading_deg_abs_mean"] = float(np.mean([abs(r["heading_deg"]) for r in rows]))
    cats = sorted({r["category"] for r in rows})
    summary["windowed_global_mm_by_category"] = {
        c: float(np.mean([r["windowed_global_mm"] for r in rows if r["category"] == c]))
        for c in cats}
    summary["clips_by_category"] = {c: sum(r["category"] == c for r in rows) for c in cats}
    return {"clips": len(rows), "summary": summary, "per_clip": rows}


def main() -> None:
    def extra(p):
        p.add_argument("--run", default=None, help="run directory with a trained tokenizer")
        p.add_argument("--data", default=None, help="dataset directory")
        p.add_argument("--split", default="val")
        p.add_argument("--clips", type=int, default=200, help="the split's first N clips")

    args = _common.parse_args(__doc__.splitlines()[0], extra)
    with tempfile.TemporaryDirectory() as tmp:
        if args.smoke:
            config = load_config("tiny")
            args.data, args.clips = Path(tmp) / "data", 4
            write_synthetic_dataset(args.data, clips_per_category=4, seed=3)
            dataset = MotionDataset.load(args.data, config.data, args.split)
            model = build_tokenizer(config, mean=dataset.mean, std=dataset.std)
            model.eval()
            books = model.init_codebooks().codebook
        elif args.run is None or args.data is None:
            raise SystemExit("whole_clip_error: --run and --data are required (or --smoke)")
        else:
            model, codebooks = load_vq(args.run)
            config = load_vq_config(args.run)
            books = codebooks.codebook
            dataset = MotionDataset.load(args.data, config.data, args.split)
        result = measure(model, books, dataset, clips=args.clips,
                         joints_num=dataset.config.joints_num)
    result = {"benchmark": "whole_clip_error", "smoke": bool(args.smoke), "run": args.run,
              "data": str(args.data), "split": args.split,
              "window_frames": config.data.window_size,
              "kcb_windowed": config.vq.decodes_windowed, **result}
    text = json.dumps(result, indent=1)
    print(json.dumps({"benchmark": result["benchmark"], "clips": result["clips"],
                      "summary": result["summary"]}, indent=1))
    if args.out:
        fs.write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
