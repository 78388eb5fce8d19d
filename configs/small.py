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
        # No TCC loss: at this learning rate the TCC regression destabilised the tokenizer in
        # three runs (loss NaN at step 3074 with the official variance + 1e-8; at 610 with the
        # variance clamped to >= 1e-3; at 1950 with variance + 1e-3: the encoder's latents grow
        # to sharpen the soft neighbours and the commitment loss explodes), and at small sizes
        # TCC cost reconstruction and generation FID (docs/quality.md, the TCC experiment).
        vq_train=VQTrainConfig(batch_size=32, num_steps=8_000, warmup_steps=200, tcc_weight=0.0,
                               lr_milestones=(4_000,), learning_rate=1e-3, log_every=50,
                               checkpoint_every=1000, eval_every=500, eval_windows=128,
                               keep_checkpoints=8),
        transformer=TransformerConfig(latent_dim=128, num_layers=3, num_heads=4, ff_dim=256,
                                      dropout=0.1),
        transformer_train=TransformerTrainConfig(batch_size=32, num_steps=5_000,
                                                 warmup_steps=200, lr_milestones=(4_000,),
                                                 learning_rate=1e-3, log_every=50,
                                                 checkpoint_every=1000, eval_every=1000),
        evaluator=EvaluatorConfig(dim_text_hidden=256, dim_motion_hidden=256,
                                  dim_movement_enc_hidden=256, dim_movement_latent=256,
                                  dim_coemb_hidden=256, movement_steps=1500, num_steps=3000,
                                  learning_rate=1e-3, log_every=50, checkpoint_every=1000,
                                  eval_every=500),
    )
