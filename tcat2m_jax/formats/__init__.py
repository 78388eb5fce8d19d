"""File formats read and written without Flax or the rest of the package.

    torch_zip   `torch.save` / TorchScript archives as numpy, safely (no torch, no pickled code)
    state_dict  flat `{name: array}` dicts from `.npz` and torch files, `require` for a key
    npy         one `.npy` array of real floats, checked (`read_float_array`, `check_magnitude`)
    bvh         the BVH text format: `read_bvh`, its forward kinematics, `format_bvh`
"""
