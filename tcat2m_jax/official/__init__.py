"""The official TCA-T2M / MoMask releases, imported without torch (docs/official_import.md).

    release      `tcat2m import-official`: a release folder -> a run directory of ours
    options      the official `opt.txt` option files -> our `Config`
    tokenizer    the RVQ-VAE's state_dict -> `nn.rvq_vae.RVQVAE`
    transformers the masked / residual transformers' and length estimator's state_dicts
    evaluator    the T2M evaluator (`finest.tar`, `text_mot_match`) -> `nn.evaluator`
    fill         the one module that fills Flax modules from official names (`StateDictReader`)

Files are read by `formats/` (torch zip archives, state dicts) with no torch and no pickled code.
"""
