"""The CPU quality config: the whole model trained on the synthetic data within an hour on 2 cores.

    tcat2m data synth --out D --clips-per-category 300 --seed 29
    tcat2m train-evaluator --config small --data D --workdir W
    for s in vq mask res length; do tcat2m train-$s --config small --data D --workdir W; done

Wider and ten to forty times longer than `tiny` (whose 300 steps per stage stop far from
convergence): a 128-wide tokenizer with 4 x 128 codes, 3-layer transformers of width 128, and an
evaluator wide enough to tell a fast or a backwards walk from a plain one. The measured curves,
wall times and the metrics this config reaches are in docs/quality.md.
"""

from tcat2m_jax.config import (
    Config,
    DataConfig,
    EvaluatorConfig,
    GenerationConfig,
    TransformerConfig,
    TransformerTrainConfig,
    VQConfig,
    VQTrainConfig,
)


def get_config() -> Config:
    return Config(
        name="small",
        data=DataConfig(num_categories=12),
        vq=VQConfig(width=128, code_dim=128, depth=2, num_codes=128, num_quantizers=4,
                    kcb_layers=1, kcb_heads=4, kcb_ff_dim=256),
        # lr 3e-4 and no TCC loss: at lr 1e-3 the tokenizer's encoder output blew up (the
        # commitment loss to 1e13, then NaN) in every run, at step 3074 and 1950 with TCC (the
        # TCC regression exploded first), at 610 with its variance clamped, at 1322 without
        # TCC (docs/quality.md). TCC stays off here: at lr 3e-4 and weight 0.1 it trains (two
        # spikes, no NaN) to a coarser tokenizer (val MPJPE 24.4 against 14.4 mm) whose base layer
        # repeats its codes and no longer carries the gait's rhythm (walks passing on val with the
        # true base layer 0.10 against 0.93, generated 0.07 against 0.30).
        vq_train=VQTrainConfig(batch_size=32, num_steps=8_000, warmup_steps=200, tcc_weight=0.0,
                               lr_milestones=(6_000,), learning_rate=3e-4, log_every=50,
                               checkpoint_every=1000, eval_every=500, eval_windows=128,
                               keep_checkpoints=8),
        # 3 layers: 6 (both transformers) at this schedule trained worse, the residual one not
        # at all (masked val token accuracy 0.489 against 0.612 at 22000 steps, walks passing
        # on val 0.03 against 0.30; docs/quality.md, "Depth"). Rotary positions (ours, beside
        # the official sinusoidal ones): on one tokenizer and seed, val token accuracy 0.653 ->
        # 0.68 and val walks / runs at a steady rhythm 0.70 / 0.70 -> 0.93 / 0.90
        # (docs/quality.md, "Rotary positions").
        transformer=TransformerConfig(latent_dim=128, num_layers=3, num_heads=4, ff_dim=256,
                                      dropout=0.1, rotary=True),
        # The residual transformer and the length estimator.
        transformer_train=TransformerTrainConfig(batch_size=32, num_steps=5_000,
                                                 warmup_steps=200, lr_milestones=(4_000,),
                                                 learning_rate=1e-3, log_every=50,
                                                 checkpoint_every=1000, eval_every=1000),
        # The masked transformer: its gait's rhythm needs the steps (walks passing on val 0.07
        # at 5000 steps, 0.30 at 22000 on one tokenizer), and 12000 at lr 1e-3 (x0.1 at 6000
        # instead: 0.10), and the official recipe's batch of 64: on one tokenizer, masked seeds
        # 1 and 2 at batch 64 keep the rhythm of val walks / runs 0.70 / 0.70 and 0.67 / 0.43,
        # at batch 32 (30000 steps) 0.63 / 0.43 and 0.37 / 0.17 (seeds 3, 4: 0.37 / 0.20, 0.43 /
        # 0.37). Three tokenizers spread the gait as widely (val walks 0.10 / 0.50 / 0.63 at
        # batch 32). The shipped model is seed 1 (`--set vq_train.seed=1 ...`), chosen on val.
        # The generator trains in 54 min on 2 cores, the masked stage 37 (docs/quality.md).
        mask_train=TransformerTrainConfig(batch_size=64, num_steps=22_000, warmup_steps=200,
                                          lr_milestones=(12_000,), learning_rate=1e-3,
                                          log_every=50, checkpoint_every=1000, eval_every=2000),
        # Guidance 2 instead of 4: chosen on the val split (benchmarks/quality.py
        # --sweep-sampling): FID 0.034 against 0.238, walks passing the gait check 0.47 against
        # 0.41, top-3 the same. Choice temperature 0 (MoMask's re-masking rule): with the
        # shipped recipe's 30000-step masked transformer, walks passing on val 0.28 against 0.19
        # at MaskGIT's noise of 2 (FID 0.009 against 0.007; at 15000 steps the noise had lowered
        # FID 0.026 -> 0.016; docs/quality.md).
        generation=GenerationConfig(cond_scale=2.0, choice_temperature=0.0),
        evaluator=EvaluatorConfig(dim_text_hidden=256, dim_motion_hidden=256,
                                  dim_movement_enc_hidden=256, dim_movement_latent=256,
                                  dim_coemb_hidden=256, movement_steps=1500, num_steps=3000,
                                  learning_rate=1e-3, log_every=50, checkpoint_every=1000,
                                  eval_every=500),
    )
