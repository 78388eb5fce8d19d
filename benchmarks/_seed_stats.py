"""Statistics over seeds, shared by the benchmarks that compare training arms (quality, ablations).

    seed_summary(values) -> {"mean", "sd", "n", "conf95", "t95", "min", "max", "values"}
    compare(a, b) -> {"difference", "interval_of_difference", "exceeds_interval",
                      "welch_t95", "exceeds_welch_t95"}

`conf95` is 1.96 sd / sqrt(n) (the quality benchmark's interval); `t95` the Student-t interval
t_{0.975, n-1} sd / sqrt(n), honest at 3 seeds where 1.96 is too narrow (t = 4.30 at n = 3).
A difference a - b "exceeds the seed interval" when |a - b| > 1.96 sqrt(s_a^2/n_a + s_b^2/n_b)
(quality.py's column) and, stricter, the Welch t interval (Welch-Satterthwaite degrees of
freedom). Non-finite values (a diverged run's NaN) are dropped and counted out of `n`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def _t_quantile(df: float) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, df))


def seed_summary(values: Sequence[float]) -> dict[str, Any]:
    """Mean, sample std, 95% intervals (normal and Student-t), min and max of the finite
    `values`; None for what one value cannot give."""
    arr = np.asarray([float(v) for v in values], np.float64)
    arr = arr[np.isfinite(arr)]
    n = int(arr.size)
    sd = float(arr.std(ddof=1)) if n > 1 else None
    return {"mean": float(arr.mean()) if n else None, "sd": sd, "n": n,
            "conf95": 1.96 * sd / math.sqrt(n) if sd is not None else None,
            "t95": _t_quantile(n - 1) * sd / math.sqrt(n) if sd is not None else None,
            "min": float(arr.min()) if n else None, "max": float(arr.max()) if n else None,
            "values": arr.tolist()}


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """`a` - `b` of two `seed_summary`s, and whether it exceeds the seed-to-seed interval."""
    if a["mean"] is None or b["mean"] is None:
        return {"difference": None, "interval_of_difference": None, "exceeds_interval": None,
                "welch_t95": None, "exceeds_welch_t95": None}
    diff = a["mean"] - b["mean"]
    out: dict[str, Any] = {"difference": diff, "interval_of_difference": None,
                           "exceeds_interval": None, "welch_t95": None,
                           "exceeds_welch_t95": None}
    if a["sd"] is None or b["sd"] is None:
        return out
    va, vb = a["sd"] ** 2 / a["n"], b["sd"] ** 2 / b["n"]
    bound = 1.96 * math.sqrt(va + vb)
    out["interval_of_difference"] = bound
    out["exceeds_interval"] = bool(abs(diff) > bound)
    if va + vb > 0:
        df = (va + vb) ** 2 / (va**2 / (a["n"] - 1) + vb**2 / (b["n"] - 1))
        welch = _t_quantile(df) * math.sqrt(va + vb)
    else:  # identical values in both arms: any difference is beyond the interval
        welch = 0.0
    out["welch_t95"] = welch
    out["exceeds_welch_t95"] = bool(abs(diff) > welch)
    return out
