"""How the process runs, apart from the model: the allocator, XLA's compile cache, progress lines.

    malloc         glibc malloc settings for long runs (set before JAX starts)
    compile_cache  the persistent XLA compilation cache
    progress       a one-line progress bar with rate and ETA on stderr
"""
