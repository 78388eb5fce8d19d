"""The ablation grid as data: variants (config overrides), groups (the paper's tables), sizes.

    GRIDS["paper" | "smoke"] -> GridSize        the base config, data and steps of a grid
    variants_of(size) -> list[Variant]          the variants a grid runs, in table order
    cells(size, seeds) -> list[Cell]            variants x seeds, each named "<variant>__s<seed>"
    select(cells, pattern=None, shard=None)     the cells one process runs
    cell_config(size, variant, seed) -> Config  the base config with the variant's overrides

A variant is a set of config overrides (`Config.replace` sections); the same variant appears in
every table it belongs to (the full model is the reference row of most of them) and is trained
once per seed. The paper's numbers (HumanML3D, Tables 3-5) are those quoted in issue 33; where
the paper gives only a ranking (cycle length, codebook shape) no number is written.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Any

from tcat2m_jax.config import Config, load_config


@dataclass(frozen=True)
class Variant:
    """One configuration of the grid: `overrides` {section: {field: value}} over the base."""

    name: str
    title: str
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class Group:
    """One table: its rows (variant names), the reference row, and the paper's claim about
    the non-reference rows on each metric ("reference better" or no claim)."""

    name: str
    title: str
    reference: str
    rows: tuple[str, ...]
    # metric -> the rows on which the paper says the reference is better
    claims: dict[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class GridSize:
    """What every cell of a grid shares: the base config (a preset plus overrides), the
    synthetic split, the evaluator's and the tokenizer's steps, the evaluated split."""

    name: str
    config: str
    base_overrides: dict[str, dict[str, Any]]
    vq_steps: int
    clips_per_category: int
    data_seed: int
    eval_split: str
    eval_batch: int
    groups: tuple[str, ...]  # the tables this grid runs (their rows' union is its variants)


def _codebooks(k: int, d: int) -> dict[str, dict[str, Any]]:
    return {"vq": {"num_codes": k, "code_dim": d}}


# Equal-capacity codebook shapes K x D (the paper: 512x512, 1024x256, 2048x128, 4096x64), scaled
# to the base config's K0 x D0 by `variants_of`: K0 x D0, 2K0 x D0/2, 4K0 x D0/4, 8K0 x D0/8.
CODEBOOK_FACTORS = (1, 2, 4, 8)

VARIANTS = (
    Variant("full", "full model (KCB, TCC, RVQ)"),
    Variant("no_kcb", "without KCB", {"vq": {"use_kcb": False}}),
    Variant("no_tcc", "without TCC", {"vq_train": {"tcc_weight": 0.0}}),
    Variant("no_kcb_tcc", "without KCB and TCC",
            {"vq": {"use_kcb": False}, "vq_train": {"tcc_weight": 0.0}}),
    Variant("no_rvq", "without residual quantization (1 quantizer)",
            {"vq": {"num_quantizers": 1}}),
    Variant("no_all", "without KCB, TCC and RVQ",
            {"vq": {"use_kcb": False, "num_quantizers": 1}, "vq_train": {"tcc_weight": 0.0}}),
    # The released code's TCC (docs/fidelity.md): channels aligned as time, on the quantization
    # residual, every ordered pair of the batch, plain MSE. Its stochastic matching has no
    # training switch here (ops.tcc.stochastic_alignment_loss is not wired into vq_step).
    Variant("tcc_released", "TCC as the released code computes it",
            {"vq": {"official_tcc_channels_as_time": True, "official_tcc_on_residual": True},
             "tcc": {"layout": "all_pairs", "loss_type": "regression_mse"}}),
    Variant("loss_classification", "TCC loss: classification",
            {"tcc": {"loss_type": "classification"}}),
    Variant("loss_mse", "TCC loss: regression_mse (no variance)",
            {"tcc": {"loss_type": "regression_mse"}}),
    Variant("loss_huber", "TCC loss: regression_huber", {"tcc": {"loss_type": "regression_huber"}}),
    Variant("cycle3", "cycle length 3", {"tcc": {"cycle_length": 3}}),
    Variant("cycle4", "cycle length 4", {"tcc": {"cycle_length": 4}}),
    Variant("cycle8", "cycle length 8", {"tcc": {"cycle_length": 8}}),
    Variant("codebook_x2", "codebook 2K x D/2"),
    Variant("codebook_x4", "codebook 4K x D/4"),
    Variant("codebook_x8", "codebook 8K x D/8"),
    Variant("tcc_w0.01", "TCC weight 0.01", {"vq_train": {"tcc_weight": 0.01}}),
    Variant("tcc_w0.03", "TCC weight 0.03", {"vq_train": {"tcc_weight": 0.03}}),
    Variant("tcc_w0.3", "TCC weight 0.3", {"vq_train": {"tcc_weight": 0.3}}),
)
VARIANT_NAMES = tuple(v.name for v in VARIANTS)

GROUPS = (
    Group("table3", "Table 3: components", "full",
          ("full", "no_kcb", "no_tcc", "no_kcb_tcc", "no_rvq", "no_all"),
          {"recon_fid": ("no_kcb", "no_tcc", "no_kcb_tcc", "no_rvq", "no_all"),
           "kendalls_tau": ("no_tcc",)}),
    Group("tcc_formulation", "TCC as the paper writes it vs as the released code computes it",
          "full", ("full", "tcc_released", "no_tcc"),
          {"recon_fid": ("no_tcc",), "kendalls_tau": ("no_tcc",)}),
    Group("loss_type", "Table 4: TCC loss type", "full",
          ("full", "loss_classification", "loss_mse", "loss_huber"),
          {"recon_fid": ("loss_classification", "loss_huber")}),
    Group("cycle_length", "Table 4: cycle length", "full", ("full", "cycle3", "cycle4", "cycle8"),
          {"recon_fid": ("cycle3", "cycle4", "cycle8")}),
    Group("codebook", "Table 4: codebook shape at equal capacity", "full",
          ("full", "codebook_x2", "codebook_x4", "codebook_x8"),
          {"recon_fid": ("codebook_x2", "codebook_x4", "codebook_x8")}),
    Group("tcc_weight", "TCC weight", "full", ("tcc_w0.01", "tcc_w0.03", "full", "tcc_w0.3")),
)
GROUP_NAMES = tuple(g.name for g in GROUPS)

# The paper's numbers on HumanML3D as issue 33 quotes them: (variant, metric) -> value.
PAPER = {
    ("full", "recon_fid"): 0.025, ("no_kcb", "recon_fid"): 0.042,
    ("no_tcc", "recon_fid"): 0.054, ("loss_classification", "recon_fid"): 0.113,
    ("loss_huber", "recon_fid"): 0.040,
    ("full", "gen_fid"): 0.068, ("no_tcc", "gen_fid"): 0.111,
    ("full", "kendalls_tau"): 0.2571, ("no_tcc", "kendalls_tau"): 0.1757,
}

_QUICK = {"log_every": 25}
GRIDS = {
    # Tokenizer of configs/small.py (the CPU quality config) with the paper's TCC weight, on the
    # benchmark-scale synthetic split; steps cut to fit the budget (docs/ablations.md). The
    # paper's losses only: the root-drift term (ours) stays off whatever small.py sets.
    "paper": GridSize(name="paper", config="small",
                      base_overrides={"vq_train": {"tcc_weight": 0.1, "eval_windows": 64,
                                                   "root_weight": 0.0}},
                      vq_steps=1000, clips_per_category=300, data_seed=29, eval_split="test",
                      eval_batch=32, groups=GROUP_NAMES),
    # CI: the tiny config's smallest graphs (one residual block, no KCB: they compile fastest),
    # 2 steps, 6 clips per action.
    "smoke": GridSize(name="smoke", config="tiny",
                      base_overrides={"vq": {"depth": 1, "use_kcb": False},
                                      "vq_train": {"eval_windows": 16, **_QUICK},
                                      "evaluator": {"movement_steps": 2, "num_steps": 2,
                                                    "batch_size": 16, **_QUICK}},
                      vq_steps=2, clips_per_category=6, data_seed=0, eval_split="test",
                      eval_batch=8, groups=("tcc_formulation",)),
}


@dataclass(frozen=True)
class Cell:
    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant}__s{self.seed}"


def group(name: str) -> Group:
    for g in GROUPS:
        if g.name == name:
            return g
    raise ValueError(f"group {name!r}: expected one of {', '.join(GROUP_NAMES)}")


def base_config(size: GridSize) -> Config:
    """The grid's base config: the preset with the grid's overrides, `vq_steps` steps (warm-up
    and milestones scaled), validation ~10 times per run, a checkpoint ~4 times."""
    cfg = load_config(size.config).replace(**size.base_overrides).with_steps(size.vq_steps)
    every = max(1, size.vq_steps // 10)
    return cfg.replace(vq_train={"eval_every": every,
                                 "checkpoint_every": max(1, size.vq_steps // 4),
                                 "keep_checkpoints": 2})


def variants_of(size: GridSize) -> list[Variant]:
    """The grid's variants in table order, the codebook shapes scaled to its base config, a
    cycle length that does not divide the batch with the batch rounded up to a multiple."""
    base = base_config(size).vq
    names: list[str] = []
    for g in size.groups:
        names += [r for r in group(g).rows if r not in names]
    out = []
    for v in VARIANTS:
        if v.name not in names:
            continue
        if v.name.startswith("codebook_x"):
            f = int(v.name.removeprefix("codebook_x"))
            if base.code_dim % f:
                raise ValueError(f"grid {size.name}: code_dim {base.code_dim} does not divide "
                                 f"by {f} (codebook shapes of equal capacity)")
            k, d = base.num_codes * f, base.code_dim // f
            v = Variant(v.name, f"codebook {k} x {d}", _codebooks(k, d))
        length = v.overrides.get("tcc", {}).get("cycle_length")
        batch = base_config(size).vq_train.batch_size
        if length is not None and batch % length:
            # The category sampler fills a batch with whole groups of `length` clips.
            b = -(-batch // length) * length
            v = Variant(v.name, f"{v.title} (batch {b}: whole groups of {length})",
                        {**v.overrides, "vq_train": {"batch_size": b}})
        out.append(v)
    return out


def variant(size: GridSize, name: str) -> Variant:
    for v in variants_of(size):
        if v.name == name:
            return v
    raise ValueError(f"variant {name!r}: not in grid {size.name!r}; expected one of "
                     f"{', '.join(v.name for v in variants_of(size))}")


def cells(size: GridSize, seeds: int) -> list[Cell]:
    """Every cell, seed-major (all variants of seed 0 first), so that a grid stopped early
    holds whole seeds of every variant."""
    if seeds < 1:
        raise ValueError(f"--seeds: expected >= 1, got {seeds}")
    return [Cell(v.name, s) for s in range(seeds) for v in variants_of(size)]


def parse_shard(text: str) -> tuple[int, int]:
    """`"i/n"` -> (i, n), 0 <= i < n."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard {text}: expected i/n (e.g. 0/2)") from None
    if not 0 <= i < n:
        raise ValueError(f"--shard {text}: expected 0 <= i < n")
    return i, n


def select(all_cells: list[Cell], *, pattern: str | None = None,
           shard: tuple[int, int] | None = None) -> list[Cell]:
    """The cells whose name matches the glob `pattern` (comma-separated alternatives), then
    every n-th of them from i (`shard` = (i, n)); ValueError when a pattern matches none."""
    chosen = all_cells
    if pattern:
        alternatives = [p.strip() for p in pattern.split(",") if p.strip()]
        for p in alternatives:
            if not any(fnmatch.fnmatchcase(c.name, p) for c in all_cells):
                raise ValueError(f"--cells {pattern}: {p!r} matches no cell (see --list)")
        chosen = [c for c in chosen
                  if any(fnmatch.fnmatchcase(c.name, p) for p in alternatives)]
    if shard is not None:
        i, n = shard
        chosen = chosen[i::n]
    return chosen


def cell_config(size: GridSize, cell: Cell) -> Config:
    """The base config with the cell's variant's overrides and the cell's seed."""
    cfg = base_config(size).replace(**variant(size, cell.variant).overrides)
    return cfg.replace(vq_train={"seed": cell.seed}, transformer_train={"seed": cell.seed})
