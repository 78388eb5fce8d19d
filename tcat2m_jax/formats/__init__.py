"""File formats read and written without Flax or the rest of the package.

    torch_zip   `torch.save` / TorchScript archives as numpy, safely (no torch, no pickled code)
    state_dict  flat `{name: array}` dicts from `.npz` and torch files, `require` for a key
"""
