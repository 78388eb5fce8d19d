"""What the server does with a checked request: the Python API (`tcat2m_jax.pipeline`) and the
JSON documents it answers with. Runs on the model worker's thread only.

Generated and edited motions are kept in memory (the newest `max_stored`), under a random id,
so that the page can download them (`GET /api/motions/ID/I.FORMAT`) and edit them by reference;
downloads are built on request with the package's own writers (`export.export_motion`).
"""

from __future__ import annotations

import functools
import importlib.util
import secrets
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tcat2m_jax.config import MAX_SEED
from tcat2m_jax.motion.skeleton import get_skeleton
from tcat2m_jax.pipeline import Motions, Pipeline, _bucket  # the pipeline's length buckets
from tcat2m_jax.serve.validation import (
    COND_SCALE_RENAMED,
    OLD_COND_SCALE,
    EditRequest,
    GenerateRequest,
    Limits,
    RequestError,
    encode_array,
)

# Download formats: file suffix -> (content type, what it holds).
FORMATS = {
    "bvh": ("application/octet-stream", "BVH animation (Blender, Maya, MotionBuilder)"),
    "joints.npy": ("application/octet-stream", "joint positions [T, J, 3] float32, metres"),
    "features.npy": ("application/octet-stream", "HumanML3D/KIT features [T, F] float32"),
    "gif": ("image/gif", "rendered animation"),
    "mp4": ("video/mp4", "rendered animation (needs the video extra)"),
    "smpl.npz": ("application/octet-stream", "SMPL parameters, AMASS layout (HumanML3D runs)"),
}
# Download format -> the `export` format that writes it.
EXPORTED = {"bvh": "bvh", "gif": "gif", "mp4": "mp4", "smpl.npz": "smpl"}


@functools.cache
def video_available() -> bool:
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def random_seed() -> int:
    return secrets.randbelow(MAX_SEED + 1)


class Service:
    """The model side of `tcat2m serve` for one loaded `Pipeline`."""

    def __init__(self, pipe: Pipeline, *, limits: Limits | None = None, max_stored: int = 32,
                 run_name: str = ""):
        self.pipe = pipe
        self.limits = limits or Limits()
        self.data = pipe.config.data
        self.skeleton = get_skeleton(self.data.dataset)
        self.run_name = run_name
        self.max_stored = max_stored
        self._store: OrderedDict[str, dict] = OrderedDict()
        self._store_lock = threading.Lock()  # downloads read the store from handler threads

    # -- description --------------------------------------------------------------------------

    def info(self) -> dict:
        """What a client needs to build valid requests and draw the skeleton."""
        data, g = self.data, self.pipe.config.generation
        return {
            "run": self.run_name, "dataset": data.dataset, "fps": data.fps,
            "joints": data.joints_num, "feature_dim": data.feature_dim,
            "parents": list(self.skeleton.parents),
            "chains": [list(c) for c in self.skeleton.kinematic_chains],
            "length": {"min": data.min_motion_length, "max": data.max_motion_length,
                       "multiple_of": data.unit_length,
                       "estimate": self.pipe._length is not None},
            "cond_scale": {"default": g.cond_scale, "min": self.limits.min_cond_scale,
                           "max": self.limits.max_cond_scale},
            # The old name, for pages cached before the rename; removed in the next release.
            "guidance_scale": {"default": g.cond_scale, "min": self.limits.min_cond_scale,
                               "max": self.limits.max_cond_scale, "deprecated": "use cond_scale"},
            "limits": self.limits.as_dict(), "formats": self.info_formats(),
        }

    # -- warm-up ------------------------------------------------------------------------------

    def warmup_steps(self) -> list[tuple[str, Callable[[], object]]]:
        """(what, call) for every program a default request runs: one generation per length
        bucket (batch 1, the run's guidance), the length estimator, an edit of a full-length
        motion."""
        pipe, data = self.pipe, self.data
        lo = -(-data.min_motion_length // data.unit_length)
        buckets = sorted({_bucket(t, pipe.n_max) for t in range(lo, pipe.n_max + 1)})
        steps = [(f"generate {n * data.unit_length} frames",
                  lambda n=n: pipe.generate(["a person walks"],
                                            [min(n * data.unit_length, data.max_motion_length)]))
                 for n in buckets]
        if pipe._length is not None:
            steps.append(("estimate a length", lambda: pipe.generate(["a person walks"])))
        full = data.max_motion_length // data.unit_length * data.unit_length

        def edit():
            features = pipe.generate(["a person walks"], [full]).motion(0)[0]
            pipe.edit(features, "a person jumps", start=0, end=data.min_motion_length)

        steps.append((f"edit a {full}-frame motion", edit))
        return steps

    def warmup(self, progress: Callable[[str], None] = lambda _: None) -> float:
        """Compile every warm-up step (`progress` gets one line per step); returns seconds."""
        start = time.perf_counter()
        steps = self.warmup_steps()
        for i, (what, call) in enumerate(steps, 1):
            t0 = time.perf_counter()
            call()
            progress(f"[tcat2m serve] warm-up {i}/{len(steps)}: {what} "
                     f"({time.perf_counter() - t0:.1f} s)")
        return time.perf_counter() - start

    # -- requests -----------------------------------------------------------------------------

    def _settings(self, req: GenerateRequest | EditRequest) -> dict:
        return {} if req.cond_scale is None else {"cond_scale": req.cond_scale}

    def generate(self, req: GenerateRequest, seed: int) -> dict:
        t0 = time.perf_counter()
        lengths = None if req.length is None else [req.length]
        try:
            motions = self.pipe.generate([req.prompt], lengths, seed=seed,
                                         num_samples=req.num_samples,
                                         **self._settings(req))
        except ValueError as e:  # e.g. no length estimator in this run
            raise RequestError(400, str(e)) from None
        return self._answer(motions, req, seed, estimated=req.length is None,
                            seconds=time.perf_counter() - t0)

    def edit(self, req: EditRequest, seed: int) -> dict:
        t0 = time.perf_counter()
        features = req.features if req.features is not None else self.stored_features(*req.motion)
        if req.end > len(features):
            raise RequestError(400, f"end: {req.end} is past the motion's {len(features)} frames")
        try:
            motions = self.pipe.edit(features, req.prompt, start=req.start, end=req.end,
                                     seed=seed, **self._settings(req))
        except ValueError as e:  # e.g. a range longer than one generation window
            raise RequestError(400, str(e)) from None
        out = self._answer(motions, req, seed, estimated=False, seconds=time.perf_counter() - t0)
        out.update(start=req.start, end=req.end)
        return out

    def _answer(self, motions: Motions, req: GenerateRequest | EditRequest, seed: int, *,
                estimated: bool, seconds: float) -> dict:
        prompt, encoding = req.prompt, req.encoding
        motion_id = self._keep(motions, prompt)
        samples = []
        for i in range(len(motions)):
            features, joints = motions.motion(i)
            samples.append({
                "length": int(motions.lengths[i]), "estimated_length": estimated,
                "joints": encode_array(joints, encoding),
                "features": encode_array(features, encoding),
                "downloads": {f: f"/api/motions/{motion_id}/{i}.{f}" for f in self.info_formats()},
            })
        g = self.pipe.config.generation
        cond_scale = g.cond_scale if req.cond_scale is None else req.cond_scale
        out = {"id": motion_id, "prompt": prompt, "seed": seed, "cond_scale": cond_scale,
               "fps": motions.fps, "skeleton": motions.skeleton, "encoding": encoding,
               "samples": samples, "seconds": round(seconds, 4)}
        if req.old_name:  # answered under the name asked for, and told of the new one
            out.update({OLD_COND_SCALE: cond_scale, "deprecated": [COND_SCALE_RENAMED]})
        return out

    def info_formats(self) -> list[str]:
        """The download formats this installation writes (mp4 needs the video extra)."""
        return [f for f in FORMATS if (f != "mp4" or video_available())
                and (f != "smpl.npz" or self.data.dataset == "humanml3d")]

    # -- stored motions -----------------------------------------------------------------------

    def _keep(self, motions: Motions, prompt: str) -> str:
        motion_id = secrets.token_hex(8)
        with self._store_lock:
            self._store[motion_id] = {"motions": motions, "prompt": prompt}
            while len(self._store) > self.max_stored:
                self._store.popitem(last=False)
        return motion_id

    def _stored(self, motion_id: str, sample: int) -> tuple[Motions, str]:
        with self._store_lock:
            entry = self._store.get(motion_id)
        if entry is None:
            raise RequestError(404, f"motion {motion_id}: not found (this server keeps the "
                                    f"newest {self.max_stored} motions, in memory)")
        motions = entry["motions"]
        if not 0 <= sample < len(motions):
            raise RequestError(404, f"motion {motion_id}: no sample {sample} (it has "
                                    f"{len(motions)})")
        return motions, entry["prompt"]

    def stored_features(self, motion_id: str, sample: int) -> np.ndarray:
        return self._stored(motion_id, sample)[0].motion(sample)[0]

    def export(self, motion_id: str, sample: int, fmt: str) -> tuple[bytes, str, str]:
        """(file bytes, content type, download file name) of a stored motion."""
        if fmt not in FORMATS:
            raise RequestError(404, f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
        if fmt == "mp4" and not video_available():
            raise RequestError(404, "format mp4: needs the video extra "
                                    "(pip install \"tcat2m-jax[video]\"); download the gif")
        motions, prompt = self._stored(motion_id, sample)
        features, joints = motions.motion(sample)
        name = f"{motion_id}_{sample}.{fmt}"
        if fmt == "joints.npy":
            return _npy(joints), FORMATS[fmt][0], name
        if fmt == "features.npy":
            return _npy(features), FORMATS[fmt][0], name
        from tcat2m_jax.export import export_files, export_motion

        kind = EXPORTED[fmt]
        with tempfile.TemporaryDirectory(prefix="tcat2m-serve-") as tmp:
            stem = Path(tmp) / "motion"  # the files `Motions.save` writes (feet cleaned)
            try:
                export_motion(stem, joints=joints, features=features, formats=(kind,),
                              skeleton=motions.skeleton, fps=motions.fps, text=prompt)
            except ValueError as e:  # e.g. SMPL parameters of a KIT skeleton
                raise RequestError(404, f"format {fmt}: {e}") from None
            (path,) = export_files(stem, (kind,))
            return path.read_bytes(), FORMATS[fmt][0], name


def _npy(array: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array, np.float32))
    return buffer.getvalue()
