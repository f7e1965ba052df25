"""The fusion Q-network of the deep agents (project choice; docs/reproduction.md).

Camera branch (deep MaxPain's stack, ICDL 2018; docs/sources.md): uint8 RGB scaled to [0, 1], two 3x3
convolutions of 16 filters with stride 2 and ReLU, a 2x2 max-pool, flattened. Lidar branch:
ranges divided by the sensor's maximum range, one dense layer of 64 with ReLU. The branches
are concatenated and go through a dense layer of 256 with ReLU to one Q-value per action.
On GPUs the convolutions are patch matmuls (`PatchConv`): the grid `vmap`s the networks over
agents, each with its own kernels, and a vmapped `lax.conv` becomes a grouped convolution
with one group per agent, which makes a whole step 1.5x slower (docs/performance.md).
`conv = "patches_bf16"` builds the patches and multiplies them in bfloat16 with float32
accumulation (parameters stay float32): the uint8 frames are exact in bfloat16 and their 1/255
scale is applied after the product, so only the kernels and the second layer's activations
round. The patches of the replay minibatch are a sixth of the 255-agent step's device time
(docs/performance.md); this option halves their bytes, and `patches_conv` (the patches cut
by one fixed-kernel convolution) and `patches_shifted` (no patch tensor: one matmul per window
offset, summed) cut them other ways, in float32. Either branch may be absent (lidar-only
or camera-only observations). Q+ and Q- are two parameter sets of this same network.
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def same_windows(x: jax.Array, size: int, stride: int) -> list[jax.Array]:
  """[..., H, W, C] -> size*size arrays [..., ceil(H/s), ceil(W/s), C]: the input under each
  offset (row, column) of a size x size window at stride s, SAME padding (zeros, the extra
  row/column at the end, as `lax.conv` pads), in the order of a flax kernel [size, size, C, F]."""
  h, w = x.shape[-3], x.shape[-2]
  outs, pads = [], []
  for n in (h, w):
    out = -(-n // stride)
    total = max((out - 1) * stride + size - n, 0)
    outs.append(out)
    pads.append((total // 2, total - total // 2))
  x = jnp.pad(x, [(0, 0)] * (x.ndim - 3) + pads + [(0, 0)])
  ho, wo = outs
  return [x[..., i:i + (ho - 1) * stride + 1:stride, j:j + (wo - 1) * stride + 1:stride, :]
          for i in range(size) for j in range(size)]


def same_patches(x: jax.Array, size: int, stride: int) -> jax.Array:
  """[..., H, W, C] -> [..., ceil(H/s), ceil(W/s), size*size*C]: the windows of same_windows
  side by side, ordered (row, column, channel) like a flax kernel [size, size, C, F]
  flattened."""
  return jnp.concatenate(same_windows(x, size, stride), axis=-1)


def conv_patches(x: jax.Array, size: int, stride: int) -> jax.Array:
  """same_patches' windows ordered (channel, row, column), cut by one convolution with a
  fixed 0/1 kernel (`lax.conv_general_dilated_patches`) over every leading axis at once: the
  kernel is shared, so under the grid's vmap it stays one ungrouped convolution. Precision
  HIGHEST keeps the copy exact where a GPU would otherwise round the input to TF32."""
  lead = x.shape[:-3]
  y = jax.lax.conv_general_dilated_patches(
      x.reshape((-1,) + x.shape[-3:]), (size, size), (stride, stride), "SAME",
      dimension_numbers=("NHWC", "HWIO", "NHWC"), precision=jax.lax.Precision.HIGHEST)
  return y.reshape(lead + y.shape[1:])


PATCH_METHODS = ("concat", "conv", "shifted")


class PatchConv(nn.Module):
  """A square SAME convolution as patches @ kernel; parameters as flax's nn.Conv's.
  compute_dtype: the patches' and kernel's type in the product (None: the input's), summed
  in float32; input_scale multiplies the product (a raw uint8 frame's 1/255). method: how
  the patches are cut: concat (same_patches, slices joined by one concatenate), conv
  (conv_patches, one fixed-kernel convolution), or shifted (no patch tensor: the sum over the
  window's offsets of each offset's slice @ its [C, F] slice of the kernel)."""

  features: int
  size: int = 3
  stride: int = 1
  compute_dtype: jnp.dtype | None = None
  input_scale: float = 1.0
  method: str = "concat"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    c = x.shape[-1]
    kernel = self.param("kernel", nn.initializers.lecun_normal(),
                        (self.size, self.size, c, self.features))
    bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
    dtype = self.compute_dtype or x.dtype
    x, kernel = x.astype(dtype), kernel.astype(dtype)
    if self.method == "shifted":
      windows = same_windows(x, self.size, self.stride)
      out = sum(jnp.matmul(w, k, preferred_element_type=jnp.float32)
                for w, k in zip(windows, kernel.reshape(-1, c, self.features)))
    elif self.method == "conv":
      out = jnp.matmul(conv_patches(x, self.size, self.stride),
                       kernel.transpose(2, 0, 1, 3).reshape(-1, self.features),
                       preferred_element_type=jnp.float32)
    elif self.method == "concat":
      out = jnp.matmul(same_patches(x, self.size, self.stride),
                       kernel.reshape(-1, self.features), preferred_element_type=jnp.float32)
    else:
      raise ValueError(f"unknown patch method {self.method!r}; choose one of {PATCH_METHODS}")
    return out * self.input_scale + bias


CONVS = ("auto", "patches", "lax", "patches_bf16", "patches_conv", "patches_shifted")


def resolve_conv(conv: str) -> str:
  """"auto": patch matmuls on GPUs (a vmapped lax.conv is slow there, docs/performance.md),
  lax.conv elsewhere. On the CPU the patch matmuls round differently with the agents per
  device, enough to flip a greedy agent's near-tie in the multi-process test, while lax.conv
  keeps a grid's episodes bitwise equal over device and process layouts there."""
  if conv not in CONVS:
    raise ValueError(f"unknown conv {conv!r}; choose one of {CONVS}")
  if conv == "auto":
    return "patches" if jax.default_backend() == "gpu" else "lax"
  return conv


class FusionQNet(nn.Module):
  """obs {"image": uint8 [..., H, W, 3], "lidar": [..., n_beams]} -> Q [..., num_actions]."""

  num_actions: int
  lidar_scale: float = 3.5
  conv_features: Sequence[int] = (16, 16)
  lidar_features: int = 64
  hidden: int = 256
  conv: str = "patches"  # or "lax": the same function through lax.conv

  @nn.compact
  def __call__(self, obs: dict) -> jax.Array:
    parts = []
    if "image" in obs:
      bf16 = self.conv == "patches_bf16"
      # a uint8 frame is exact in bfloat16: its scale waits until after the first product
      x = obs["image"] if bf16 else obs["image"].astype(jnp.float32) / 255.0
      for i, f in enumerate(self.conv_features):  # nn.Conv's own names: same init
        name = f"Conv_{i}"
        if bf16:
          conv = PatchConv(f, 3, 2, compute_dtype=jnp.bfloat16,
                           input_scale=1 / 255 if i == 0 else 1.0, name=name)
        elif self.conv in ("patches", "patches_conv", "patches_shifted"):
          method = {"patches": "concat", "patches_conv": "conv", "patches_shifted": "shifted"}
          conv = PatchConv(f, 3, 2, method=method[self.conv], name=name)
        else:
          conv = nn.Conv(f, (3, 3), strides=(2, 2), padding="SAME", name=name)
        x = nn.relu(conv(x))
      x = nn.max_pool(x, (2, 2), strides=(2, 2), padding="SAME")
      parts.append(x.reshape(x.shape[:-3] + (-1,)))
    if "lidar" in obs:
      y = obs["lidar"].astype(jnp.float32) / self.lidar_scale
      parts.append(nn.relu(nn.Dense(self.lidar_features)(y)))
    if not parts:
      raise ValueError("FusionQNet needs an 'image' or a 'lidar' observation")
    h = nn.relu(nn.Dense(self.hidden)(jnp.concatenate(parts, axis=-1)))
    return nn.Dense(self.num_actions)(h)


class MLPQ(nn.Module):
  """obs {key: [..., D]} (a flat vector, such as a gymnax adapter's "obs") -> Q [...,
  num_actions]: dense layers of `hidden` units with ReLU."""

  num_actions: int
  hidden: Sequence[int] = (256,)
  key: str = "obs"

  @nn.compact
  def __call__(self, obs: dict) -> jax.Array:
    x = obs[self.key].astype(jnp.float32)
    for width in self.hidden:
      x = nn.relu(nn.Dense(width)(x))
    return nn.Dense(self.num_actions)(x)


def default_network(obs: dict, num_actions: int, *, lidar_scale: float, conv_features,
                    hidden: int, conv: str) -> nn.Module:
  """The Q-network for an observation's keys: the fusion network for a camera and/or lidar
  (the paper's robot), an MLP for a flat vector ("obs")."""
  if "image" in obs or "lidar" in obs:
    return FusionQNet(num_actions=num_actions, lidar_scale=lidar_scale,
                      conv_features=tuple(conv_features), hidden=hidden,
                      conv=resolve_conv(conv))
  if "obs" in obs:
    return MLPQ(num_actions=num_actions, hidden=(hidden,))
  raise ValueError(f"no default network for observation keys {sorted(obs)}: pass "
                   "make_train(..., network=...)")
