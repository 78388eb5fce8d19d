"""Our BVH and glTF files imported by Blender (the `bpy` module), bone by bone (docs/animation.md).

The files are written here (this environment: the package); Blender runs in a separate Python
that has `bpy` (`--blender-python`, default `$TCAT2M_BLENDER_PYTHON`; `pip install bpy` into a
venv of its own, never into the project's): it imports each file with its importer's default
axes (BVH: Forward -Z, Up Y, "Update Scene FPS"; glTF: defaults, the scene at the file's 20 fps)
and prints every pose bone's head in world space for every frame of the action (its first key:
frame 1 for the BVH, frame 0 = time 0 for the glTF). Compared with our joints
turned into Blender's Z-up world (x, -z, y): the mean / max distance per format, the frame
count and rate Blender took, the bone names it kept, and the lowest foot over the motion in
Blender's world (the floor, z = 0).

Motions: the real HumanML3D clips of `--data` (features, so the feet are cleaned as a user's
export), or in `--smoke` one synthetic clip of 40 frames. The glTF needs a body model: the
synthetic SMPL-layout body of `tests/motion/_synthetic_body.py`. Without a Python that imports
`bpy`, the benchmark reports `skipped` and exits 0 (CI runs `--smoke` without Blender).

    python benchmarks/blender_roundtrip.py [--smoke] [--blender-python PY] [--data DIR] [--out F]
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FEET = ("left_ankle", "right_ankle", "left_foot", "right_foot")

# Run by the Blender Python: argv = [script, files.json]; prints one JSON line per file.
BLENDER_SCRIPT = r'''
import json, sys
import bpy

for item in json.load(open(sys.argv[1])):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if item["kind"] == "bvh":
        bpy.ops.import_anim.bvh(filepath=item["path"], update_scene_fps=True,
                                update_scene_duration=True)
    else:
        scene.render.fps, scene.render.fps_base = 20, 1.0
        bpy.ops.import_scene.gltf(filepath=item["path"])
    arm = next(o for o in scene.objects if o.type == "ARMATURE")
    names = [b.name for b in arm.pose.bones]
    first, last = (int(round(x)) for x in arm.animation_data.action.frame_range)
    heads = []
    for f in range(item["frames"]):
        scene.frame_set(first + f)
        heads.append([list(arm.matrix_world @ b.head) for b in arm.pose.bones])
    print("RESULT " + json.dumps({"path": item["path"], "fps": scene.render.fps
                                  / scene.render.fps_base, "keys": [first, last],
                                  "scene_frames": [scene.frame_start, scene.frame_end],
                                  "names": names, "heads": heads}), flush=True)
'''


# Run by the Blender Python: argv = [script, file.glb, frame, out.png]; renders one frame of the
# imported file (Cycles on the CPU), the camera in front of the figure.
PICTURE_SCRIPT = r'''
import sys
import bpy
from mathutils import Vector

glb, frame, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = 20
bpy.ops.import_scene.gltf(filepath=glb)
scene.frame_set(frame)
arm = next(o for o in scene.objects if o.type == "ARMATURE")
pelvis = arm.matrix_world @ arm.pose.bones["pelvis"].head
bpy.ops.mesh.primitive_plane_add(size=8.0, location=(pelvis.x, pelvis.y, 0.0))
floor = bpy.context.active_object
mat = bpy.data.materials.new("floor")
mat.diffuse_color = (0.8, 0.8, 0.8, 1.0)
floor.data.materials.append(mat)
bpy.ops.object.light_add(type="SUN", location=(2.0, -3.0, 5.0))
bpy.context.active_object.data.energy = 3.0
bpy.context.active_object.rotation_euler = (0.6, 0.2, 0.3)
world = bpy.data.worlds.new("w")
world.color = (0.35, 0.38, 0.42)
scene.world = world
target = Vector((pelvis.x, pelvis.y, 0.9))
bpy.ops.object.camera_add(location=(pelvis.x + 1.2, pelvis.y - 3.6, 1.4))
cam = bpy.context.active_object
cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
scene.camera = cam
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 16
scene.render.resolution_x, scene.render.resolution_y = 480, 480
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
'''


def picture(blender_python: str, data: Path, out: Path, *, clip: str = "000000",
            frame: int = 30) -> Path:
    """Render frame `frame` of clip `clip` exported with the tube body (`.glb`) and imported
    into Blender (PICTURE_SCRIPT); returns `out`."""
    sys.path.insert(0, str(ROOT))
    from tcat2m_jax.export import export_motion
    from tcat2m_jax.motion import recover_from_ric
    from tcat2m_jax.motion.body_model import load_body_model
    from tests.motion._synthetic_body import write_tube_body

    tmp = Path(tempfile.mkdtemp())
    feats = np.load(data / "humanml3d" / "new_joint_vecs" / f"{clip}.npy").astype(np.float32)
    body = load_body_model(write_tube_body(tmp / "tube.npz", size_shape=True))
    entry = export_motion(tmp / clip, joints=np.asarray(recover_from_ric(feats, 22)),
                          features=feats, formats="mesh", body_model=body)
    (tmp / "picture.py").write_text(PICTURE_SCRIPT)
    subprocess.run([blender_python, str(tmp / "picture.py"), entry["glb"], str(frame),
                    str(Path(out).absolute())], check=True, capture_output=True, timeout=1800)
    from PIL import Image

    with Image.open(out) as im:  # 64 grey levels: a small file for the docs
        im.convert("L").quantize(64).save(out, optimize=True)
    return Path(out)


def _has_bpy(python: str | None) -> bool:
    if not python or not Path(python).exists():
        return False
    probe = subprocess.run([python, "-c", "import bpy"], capture_output=True, timeout=300)
    return probe.returncode == 0


def _to_blender(y_up: np.ndarray) -> np.ndarray:
    """`[..., 3]` Y-up (x, y, z) -> Blender's Z-up (x, -z, y), as both importers turn them."""
    return np.stack([y_up[..., 0], -y_up[..., 2], y_up[..., 1]], axis=-1)


def main() -> None:
    args = _common.parse_args(__doc__.splitlines()[0], lambda p: (
        p.add_argument("--blender-python", default=os.environ.get("TCAT2M_BLENDER_PYTHON"),
                       help="a Python with bpy (default: $TCAT2M_BLENDER_PYTHON)"),
        p.add_argument("--data", default=str(ROOT.parent / "shared" / "data"),
                       help="the real HumanML3D files"),
        p.add_argument("--picture", default=None,
                       help="also render clip 000000's imported .glb to this PNG")))
    if not _has_bpy(args.blender_python):
        _common.emit("blender_roundtrip", args, [], extra={
            "skipped": f"no Python with bpy (--blender-python {args.blender_python!r})"})
        return
    sys.path.insert(0, str(ROOT))
    from tcat2m_jax.data.synth_motions import generate_clip
    from tcat2m_jax.export import export_motion
    from tcat2m_jax.export.bone_names import JOINT_NAMES
    from tcat2m_jax.formats.bvh import bvh_forward_kinematics, read_bvh
    from tcat2m_jax.motion import extract_features, recover_from_ric
    from tcat2m_jax.motion.body_model import body_forward, load_body_model
    from tcat2m_jax.motion.skeleton import HUMANML3D
    from tests.motion._synthetic_body import write_synthetic_body

    tmp = Path(tempfile.mkdtemp())
    if args.smoke:
        clip = generate_clip(np.random.default_rng(0), "walk").joints[:41].astype(np.float32)
        feats = np.asarray(extract_features(clip, HUMANML3D))
        motions = [("synthetic_walk", feats)]
    else:
        motions = [(Path(f).stem, np.load(f)[:196].astype(np.float32))
                   for f in sorted(glob.glob(str(Path(args.data) / "humanml3d" / "new_joint_vecs"
                                                 / "*.npy")))]
    model = load_body_model(write_synthetic_body(tmp / "body.npz"))
    items, ours = [], {}
    for name, feats in motions:
        joints = np.asarray(recover_from_ric(feats, 22), np.float64)
        entry = export_motion(tmp / name, joints=joints, features=feats, formats="bvh,smpl,mesh",
                              body_model=model, up="y")
        bvh = read_bvh(entry["bvh"])
        order = [bvh["names"].index(n) for n in JOINT_NAMES["humanml3d"]]
        smpl = np.load(entry["smpl"])
        _, body = body_forward(model, smpl["betas"][:10],
                               smpl["poses"][:, :72].reshape(-1, 24, 3), smpl["trans"])
        ours[entry["bvh"]] = _to_blender(bvh_forward_kinematics(bvh)[:, order])
        ours[entry["glb"]] = _to_blender(np.asarray(body)[:, :22])
        items += [{"kind": "bvh", "path": entry["bvh"], "frames": len(joints)},
                  {"kind": "gltf", "path": entry["glb"], "frames": len(joints)}]
    (tmp / "files.json").write_text(json.dumps(items))
    (tmp / "import.py").write_text(BLENDER_SCRIPT)
    t0 = time.perf_counter()
    run = subprocess.run([args.blender_python, str(tmp / "import.py"), str(tmp / "files.json")],
                         capture_output=True, text=True, timeout=3000)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"Blender import failed:\n{run.stderr[-3000:]}")
    results = [json.loads(line[7:]) for line in run.stdout.splitlines()
               if line.startswith("RESULT ")]
    cases = []
    for item, res in zip(items, results, strict=True):
        names = res["names"]
        missing = [n for n in JOINT_NAMES["humanml3d"] if n not in names]
        heads = np.asarray(res["heads"])[:, [names.index(n) for n in JOINT_NAMES["humanml3d"]
                                             if n in names]]
        want = ours[item["path"]]
        err = np.linalg.norm(heads - want, axis=-1) if not missing else np.full(1, np.nan)
        feet = [names.index(n) for n in FEET if n in names]
        cases.append({"name": f"{Path(item['path']).stem}_{item['kind']}", "frames": item["frames"],
                      "blender_fps": res["fps"], "keys": res["keys"],
                      "scene_frames": res["scene_frames"],
                      "smpl_names_missing": missing, "mean_m": float(np.nanmean(err)),
                      "max_m": float(np.nanmax(err)),
                      "lowest_foot_z_m": float(np.asarray(res["heads"])[:, feet, 2].min())})
    extra = {"blender_wall_s": seconds}
    if args.picture:
        extra["picture"] = str(picture(args.blender_python, Path(args.data), Path(args.picture)))
    _common.emit("blender_roundtrip", args, cases, extra=extra)


if __name__ == "__main__":
    main()
