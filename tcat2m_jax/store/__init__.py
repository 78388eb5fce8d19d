"""Where trained things live on disk: run directories, a stage's `final/`, caches, shipped models.

    run_dir     the run-directory format: write and load every stage's final modules and config
    final       a stage's `final/` directory, written atomically, read with clear errors
    text_cache  text features of the captions, cached per encoder
    shipped     the trained models that ship with the package (SHA-256 checked)
"""
