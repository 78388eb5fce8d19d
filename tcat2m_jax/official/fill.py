"""Copying PyTorch state_dicts into Flax modules: `StateDictReader`, `fill_abstract`.

State dicts: `.npz` (name -> array, e.g. exported once with numpy), and torch checkpoints
(`.pt`/`.pth`/`.tar`/`.ckpt`/`.bin`: `torch.save` zip archives and TorchScript archives), read by
the restricted, tensors-only reader of `formats/torch_zip.py` (torch is never imported, and a
pickle naming any other class is refused; `formats/state_dict.py` reads the files). Importers in
`official/*.py` map the official key names onto our parameter trees with `StateDictReader`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tcat2m_jax.formats.state_dict import require
from tcat2m_jax.nn.linear import LinearT


def fill_abstract(model: nnx.Module, seed: int = 0) -> None:
    """Replace the abstract leaves left after an import into an `nnx.eval_shape` model (RNG
    keys, their counters, anything the checkpoint has no value for) by concrete ones: keys
    `fold_in(key(seed), leaf index)`, everything else zeros."""
    graphdef, state = nnx.split(model)
    leaves, treedef = jax.tree.flatten(state)
    if not any(isinstance(x, jax.ShapeDtypeStruct) for x in leaves):
        return
    base = jax.random.key(seed)
    filled = []
    for i, x in enumerate(leaves):
        if isinstance(x, jax.ShapeDtypeStruct):
            if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
                k = jax.random.fold_in(base, i)
                x = k if x.shape == () else jax.random.split(k, x.shape)
            else:
                x = jnp.zeros(x.shape, x.dtype)
        filled.append(x)
    nnx.update(model, jax.tree.unflatten(treedef, filled))


class StateDictReader:
    """Copies PyTorch-layout weights into Flax NNX layers, checking every key and shape.

    `get` returns float32 numpy (no XLA compile per transpose); the layer helpers write with
    `set_value`, so an abstract model from `nnx.eval_shape` can be filled as well. `used`
    records the (prefixed) keys read, for strict "unexpected key" checks by the caller.
    """

    def __init__(self, state: dict[str, np.ndarray], source: str, *, prefix: str = ""):
        self.state = state
        self.source = source
        self.prefix = prefix
        self.used: set[str] = set()

    def get(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        key = self.prefix + name
        value = require(self.state, key, shape, source=self.source)
        self.used.add(key)
        return np.asarray(value, np.float32)

    def param(self, param, name: str, *, scale: float = 1.0) -> None:
        """A parameter stored as is (optionally scaled)."""
        shape = tuple(param.get_value().shape)
        param.set_value(jnp.asarray(np.float32(scale) * self.get(name, shape)))

    def linear(self, linear, name: str) -> None:
        """torch Linear weight (out, in) -> kernel (in, out), or as is into a `LinearT`."""
        if isinstance(linear, LinearT):
            dout, din = linear.weight.get_value().shape
            linear.weight.set_value(jnp.asarray(self.get(f"{name}.weight", (dout, din))))
        else:
            din, dout = linear.kernel.get_value().shape
            linear.kernel.set_value(jnp.asarray(self.get(f"{name}.weight", (dout, din)).T))
        if linear.bias is not None:
            linear.bias.set_value(jnp.asarray(self.get(f"{name}.bias", (dout,))))

    def conv(self, conv, name: str) -> None:
        """torch Conv1d weight (out, in, k) -> kernel (k, in, out)."""
        k, cin, cout = conv.kernel.get_value().shape
        conv.kernel.set_value(jnp.asarray(
            self.get(f"{name}.weight", (cout, cin, k)).transpose(2, 1, 0)))
        conv.bias.set_value(jnp.asarray(self.get(f"{name}.bias", (cout,))))

    def layer_norm(self, norm, name: str) -> None:
        (d,) = norm.scale.get_value().shape
        norm.scale.set_value(jnp.asarray(self.get(f"{name}.weight", (d,))))
        norm.bias.set_value(jnp.asarray(self.get(f"{name}.bias", (d,))))

    def attention(self, mha, name: str) -> None:
        """`nn.MultiheadAttention` (packed in_proj) -> `tcat2m_jax.nn.attention`."""
        d, d3 = mha.in_proj_kernel.get_value().shape  # [D, 3D]: torch's [3D, D] transposed
        mha.in_proj_kernel.set_value(jnp.asarray(self.get(f"{name}.in_proj_weight", (d3, d)).T))
        if mha.in_proj_bias is not None:
            self.param(mha.in_proj_bias, f"{name}.in_proj_bias")
        self.linear(mha.out_proj, f"{name}.out_proj")
