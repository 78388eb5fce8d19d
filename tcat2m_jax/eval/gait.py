"""Does a walk step and a jump leave the ground? Checks of a motion's joints, not of features.

    gait_measures(joints [T, J, 3], *, fps, feet=HUMANML3D_FEET) -> GaitMeasures
    gait_reference(measures) -> GaitReference           (the band of a category's ground truth)
    gait_passes(m, reference) -> dict[str, bool]         (each criterion, and "pass")
    jump_apex(joints [T, J, 3], *, root=0) -> float       (metres above the standing height)
    jump_passes(apex, reference_apex, *, fraction=0.8) -> bool
    foot_heights(joints [T, J, 3], *, feet) -> (h_L [T], h_R [T])
    stride_periods(d [T], *, fps) -> [P] seconds         (between upward crossings of d)
    stuttered(joints [T, J, 3], *, fps) -> [T', J, 3]    (replayed at a wavering tempo)

R-precision and FID say whether a motion matches its caption in the evaluator's embedding; they
cannot see a walk whose legs barely move while the body glides forward. These checks read the
joints directly (y up, metres, `recover_from_ric` of the features):

**Gait** (walk, run). Per foot, its height h(t) = the lower of its ankle and toe joints. In a
walk the feet take turns leaving the floor, so the left-minus-right height d(t) = h_L - h_R
oscillates once per stride and the two heights are anti-correlated. Measured:
- `lift`: the standard deviation of d(t) (metres): frozen or sliding legs have ~0;
- `anti_phase`: the correlation of h_L and h_R about their means (-1: perfect alternation);
- `stride_hz`: d(t)'s dominant frequency (strides per second; FFT peak in 0.3-4 Hz, the mean
  removed, a Hann window);
- `stride_m`: the root's horizontal path length divided by the number of strides (metres per
  stride, the distance covered by one left + one right step);
- `period_cv`: how steady the rhythm is, the coefficient of variation (std / mean) of the
  stride periods, the times between d(t)'s successive upward crossings of its mean (with a
  hysteresis of 0.3 std: a crossing counts once d has been below -0.3 std, then above +0.3
  std); NaN when the clip holds fewer than two whole strides. A walk that stalls for a second
  and then hurries on keeps a dominant frequency in the band but not a steady period.
A motion passes when it alternates (`anti_phase` <= -0.2), lifts its feet (`lift` >= half the
category's ground-truth 5th percentile), its stride frequency and length lie in the
ground-truth band of its category widened by 20% on each side: [0.8 p5, 1.2 p95], and its
rhythm is steady: `period_cv` <= 1.2 x the category's ground-truth 95th percentile, or
`STEADY_FLOOR` (0.1: a tempo that wavers by a tenth) when that is larger, since synthetic
ground truth keeps an almost exact period (clips too short to measure count as steady). The band is
the category's, not the paired clip's: a caption says "walks fast" or "walks in a circle", not
the cadence, so any ground-truth walk of the category is a correct answer. By construction
nearly every ground-truth clip passes (the tests check it on real synthetic clips), a clip with
frozen legs fails on `lift` and `anti_phase`, a glide (legs moving on the spot while the root
travels) fails on `stride_m` or `lift`, and a stutter (the same clip played alternately slower
and faster) fails on `period_cv`.

**Jump.** The root's apex above its standing height: max over frames of the root height minus
its median (a jump clip stands most of the time; crouching lowers the median only slightly).
A crouch that never leaves the ground has an apex of a few centimetres at most. A motion passes
when its apex is at least `fraction` (0.8) of the reference apex: the ground truth's mean over
the category (what the issue asks), reported beside the ground truth's own pass rate, since
individual ground-truth jumps range from low hops to high ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# (ankle, toe) joints of the left and right foot.
HUMANML3D_FEET = ((7, 10), (8, 11))
KIT_FEET = ((19, 20), (14, 15))
FEET = {22: HUMANML3D_FEET, 21: KIT_FEET}
GAIT_CATEGORIES = ("walk", "run")
JUMP_CATEGORIES = ("jump",)
ANTI_PHASE_MAX = -0.2
BAND_MARGIN = 0.2
MIN_STRIDE_HZ, MAX_STRIDE_HZ = 0.3, 4.0
CROSSING_HYSTERESIS = 0.3  # x std of d(t)
STEADY_FLOOR = 0.1


class GaitMeasures(NamedTuple):
    lift: float        # std of h_L - h_R, metres
    anti_phase: float  # corr(h_L, h_R)
    stride_hz: float   # strides per second
    stride_m: float    # root path per stride, metres
    period_cv: float   # std / mean of the stride periods; NaN under two whole strides


@dataclass(frozen=True)
class GaitReference:
    """The ground-truth band of one category (`gait_reference`)."""

    min_lift: float
    stride_hz: tuple[float, float]
    stride_m: tuple[float, float]
    max_period_cv: float
    clips: int


def _check_joints(joints: np.ndarray, feet) -> np.ndarray:
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise ValueError(f"joints: expected [T, J, 3], got shape {joints.shape}")
    if joints.shape[0] < 8:
        raise ValueError(f"joints: expected at least 8 frames, got {joints.shape[0]}")
    if max(max(f) for f in feet) >= joints.shape[1]:
        raise ValueError(f"feet {feet}: joint index out of range for J={joints.shape[1]}")
    return joints


def gait_measures(joints, *, fps: float, feet=HUMANML3D_FEET, root: int = 0) -> GaitMeasures:
    """The four gait measures of one motion `joints [T, J, 3]` (see the module docstring)."""
    joints = _check_joints(joints, feet)
    h_l, h_r = _foot_heights(joints, feet)
    d = h_l - h_r
    lift = float(d.std())
    a, b = h_l - h_l.mean(), h_r - h_r.mean()
    denom = float(np.sqrt((a * a).sum() * (b * b).sum()))
    anti_phase = float((a * b).sum() / denom) if denom > 1e-12 else 0.0
    t = len(d)
    window = np.hanning(t)
    spectrum = np.abs(np.fft.rfft((d - d.mean()) * window))
    freqs = np.fft.rfftfreq(t, 1.0 / fps)
    band = (freqs >= MIN_STRIDE_HZ) & (freqs <= MAX_STRIDE_HZ)
    stride_hz = float(freqs[band][np.argmax(spectrum[band])]) if band.any() else 0.0
    if band.any():  # parabolic refinement of the peak between FFT bins
        k = int(np.flatnonzero(band)[np.argmax(spectrum[band])])
        if 0 < k < len(spectrum) - 1:
            y0, y1, y2 = spectrum[k - 1], spectrum[k], spectrum[k + 1]
            den = y0 - 2 * y1 + y2
            if abs(den) > 1e-12:
                stride_hz = float((k + 0.5 * (y0 - y2) / den) * fps / t)
    periods = stride_periods(d, fps=fps)
    period_cv = float(periods.std() / periods.mean()) if len(periods) >= 2 else float("nan")
    path = np.linalg.norm(np.diff(joints[:, root, [0, 2]], axis=0), axis=1).sum()
    strides = stride_hz * t / fps
    stride_m = float(path / strides) if strides > 0 else 0.0
    return GaitMeasures(lift=lift, anti_phase=anti_phase, stride_hz=stride_hz,
                        stride_m=stride_m, period_cv=period_cv)


def foot_heights(joints, *, feet=HUMANML3D_FEET) -> tuple[np.ndarray, np.ndarray]:
    """(h_L [T], h_R [T]): each foot's height, the lower of its ankle and toe joints, of
    `joints [T, J, 3]` (y up); their difference is the d(t) of the gait measures."""
    return _foot_heights(_check_joints(joints, feet), feet)


def _foot_heights(joints: np.ndarray, feet) -> tuple[np.ndarray, np.ndarray]:
    """`foot_heights` of joints already checked by `_check_joints`."""
    h_l, h_r = (joints[:, list(f), 1].min(axis=1) for f in feet)
    return h_l, h_r


def stride_periods(d: np.ndarray, *, fps: float) -> np.ndarray:
    """Seconds between the successive upward crossings of `d [T]`'s mean, each counted once
    `d` has gone below -h and then above +h, h = `CROSSING_HYSTERESIS` x its std (a wobble
    near the mean is not a stride). [P] periods, P >= 0."""
    d = np.asarray(d, np.float64) - np.mean(d)
    h = CROSSING_HYSTERESIS * float(d.std())
    ups, armed = [], False
    for k, v in enumerate(d):
        if v < -h:
            armed = True
        elif v > h and armed:
            ups.append(k)
            armed = False
    return np.diff(np.asarray(ups, np.float64)) / fps


def gait_reference(measures: list[GaitMeasures]) -> GaitReference:
    """The band of a category's ground-truth clips: half the 5th percentile of `lift`, the
    5th-95th percentile of stride frequency and length widened by `BAND_MARGIN`, and the
    steadiness bound: the 95th percentile of `period_cv` widened by it, at least
    `STEADY_FLOOR`."""
    if len(measures) < 2:
        raise ValueError(f"gait_reference: expected the measures of >= 2 ground-truth clips, "
                         f"got {len(measures)}")
    m = np.asarray(measures, np.float64)                                  # [N, 5]
    lo, hi = np.percentile(m, 5, axis=0), np.percentile(m, 95, axis=0)
    cvs = m[:, 4][np.isfinite(m[:, 4])]
    cv_hi = float(np.percentile(cvs, 95)) if len(cvs) else 0.0
    return GaitReference(min_lift=0.5 * float(lo[0]),
                         stride_hz=((1 - BAND_MARGIN) * float(lo[2]),
                                    (1 + BAND_MARGIN) * float(hi[2])),
                         stride_m=((1 - BAND_MARGIN) * float(lo[3]),
                                   (1 + BAND_MARGIN) * float(hi[3])),
                         max_period_cv=max((1 + BAND_MARGIN) * cv_hi, STEADY_FLOOR),
                         clips=len(measures))


def gait_passes(m: GaitMeasures, ref: GaitReference) -> dict[str, bool]:
    """Each criterion of the gait check, and `pass` (all of them)."""
    out = {
        "alternates": m.anti_phase <= ANTI_PHASE_MAX,
        "lifts_feet": m.lift >= ref.min_lift,
        "stride_hz": ref.stride_hz[0] <= m.stride_hz <= ref.stride_hz[1],
        "stride_m": ref.stride_m[0] <= m.stride_m <= ref.stride_m[1],
        "steady": not m.period_cv > ref.max_period_cv,  # NaN (too short to tell): steady
    }
    out["pass"] = all(out.values())
    return out


def stuttered(joints, *, fps: float, period_s: float = 3.0, feet=HUMANML3D_FEET
              ) -> np.ndarray:
    """`joints [T, J, 3]` replayed at alternately 0.5x and 1.5x speed, `period_s` seconds per
    cycle (linear interpolation between frames; it ends where the clip does): the same poses
    and path at a wavering tempo. The unsteady motion the steadiness criterion must fail
    (tests/eval/test_gait.py, benchmarks/gait_rhythm.py --smoke)."""
    joints = _check_joints(joints, feet)
    t = np.arange(len(joints)) / fps
    speed = 1.0 + 0.5 * np.sign(np.sin(2 * np.pi * t / period_s))
    source = np.minimum(np.cumsum(speed) - speed[0], len(joints) - 1)
    lo = np.floor(source).astype(int)
    hi = np.minimum(lo + 1, len(joints) - 1)
    w = (source - lo)[:, None, None]
    end = max(int(np.searchsorted(source, len(joints) - 1)), 8)
    return ((1 - w) * joints[lo] + w * joints[hi])[:end]


def jump_apex(joints, *, root: int = 0) -> float:
    """The root's highest point above its median height, metres (`joints [T, J, 3]`, y up)."""
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[-1] != 3 or len(joints) < 2:
        raise ValueError(f"joints: expected [T >= 2, J, 3], got shape {joints.shape}")
    height = joints[:, root, 1]
    return float(height.max() - np.median(height))


def jump_passes(apex: float, reference_apex: float, *, fraction: float = 0.8) -> bool:
    """The jump leaves its standing height by at least `fraction` of the reference apex."""
    if reference_apex <= 0:
        raise ValueError(f"reference_apex: expected > 0 (metres), got {reference_apex}")
    return apex >= fraction * reference_apex


# ---------------------------------------------------------------------------------------------
# over a set of motions


def category_references(motions, *, fps: float, feet=HUMANML3D_FEET) -> dict:
    """The references of the checks from ground-truth motions: `motions` an iterable of
    `(category, joints [T, J, 3])`. Returns {"gait": {category: GaitReference} for the gait
    categories present, "jump_apex": mean apex of the jump clips, or None}."""
    gait: dict[str, list[GaitMeasures]] = {}
    apexes = []
    for category, joints in motions:
        if category in GAIT_CATEGORIES:
            gait.setdefault(category, []).append(gait_measures(joints, fps=fps, feet=feet))
        elif category in JUMP_CATEGORIES:
            apexes.append(jump_apex(joints))
    return {"gait": {c: gait_reference(m) for c, m in gait.items() if len(m) >= 2},
            "jump_apex": float(np.mean(apexes)) if apexes else None}


class MotionChecks:
    """Collects the gait and jump checks of motions against `references`
    (`category_references` of the ground truth); `summary()` gives the pass rates."""

    def __init__(self, references: dict, *, fps: float, feet=HUMANML3D_FEET):
        self.references, self.fps, self.feet = references, fps, feet
        self.gait: dict[str, list[dict]] = {}
        self.jumps: list[float] = []

    def add(self, category: str, joints) -> None:
        """One motion `joints [T, J, 3]` (its valid frames) of `category`."""
        ref = self.references["gait"].get(category)
        if ref is not None:
            m = gait_measures(joints, fps=self.fps, feet=self.feet)
            # Measures and criteria apart: two criteria share their measure's name.
            self.gait.setdefault(category, []).append({"measures": m._asdict(),
                                                       "passes": gait_passes(m, ref)})
        elif category in JUMP_CATEGORIES and self.references["jump_apex"]:
            self.jumps.append(jump_apex(joints))

    def summary(self) -> dict:
        """{category: {"samples", "pass_rate", per-criterion rates, measure means}} for the gait
        categories, and "jump": {"samples", "pass_rate", "apex_mean", "reference_apex"}."""
        out: dict = {}
        for category, rows in sorted(self.gait.items()):
            keys = ("alternates", "lifts_feet", "stride_hz", "stride_m", "steady")
            out[category] = {
                "samples": len(rows),
                "pass_rate": float(np.mean([r["passes"]["pass"] for r in rows])),
                **{f"{k}_rate": float(np.mean([r["passes"][k] for r in rows])) for k in keys},
                **{f"{k}_mean": _mean([r["measures"][k] for r in rows])
                   for k in GaitMeasures._fields},
            }
        if self.jumps:
            ref = self.references["jump_apex"]
            out["jump"] = {"samples": len(self.jumps),
                           "pass_rate": float(np.mean([jump_passes(a, ref)
                                                       for a in self.jumps])),
                           "apex_mean": float(np.mean(self.jumps)), "reference_apex": ref}
        return out


def _mean(values: list[float]) -> float | None:
    """The mean of the finite values (a short clip has no `period_cv`), None if there are none."""
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else None
