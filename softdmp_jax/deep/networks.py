"""The fusion Q-network of the deep agents (project choice; docs/reproduction.md).

Camera branch (the earlier DMP's stack, NOTES.md): uint8 RGB scaled to [0, 1], two 3x3
convolutions of 16 filters with stride 2 and ReLU, a 2x2 max-pool, flattened. Lidar branch:
ranges divided by the sensor's maximum range, one dense layer of 64 with ReLU. The branches
are concatenated and go through a dense layer of 256 with ReLU to one Q-value per action.
Either branch may be absent (lidar-only or camera-only observations). Q+ and Q- are two
parameter sets of this same network.
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class FusionQNet(nn.Module):
  """obs {"image": uint8 [..., H, W, 3], "lidar": [..., n_beams]} -> Q [..., num_actions]."""

  num_actions: int
  lidar_scale: float = 3.5
  conv_features: Sequence[int] = (16, 16)
  lidar_features: int = 64
  hidden: int = 256

  @nn.compact
  def __call__(self, obs: dict) -> jax.Array:
    parts = []
    if "image" in obs:
      x = obs["image"].astype(jnp.float32) / 255.0
      for f in self.conv_features:
        x = nn.relu(nn.Conv(f, (3, 3), strides=(2, 2), padding="SAME")(x))
      x = nn.max_pool(x, (2, 2), strides=(2, 2), padding="SAME")
      parts.append(x.reshape(x.shape[:-3] + (-1,)))
    if "lidar" in obs:
      y = obs["lidar"].astype(jnp.float32) / self.lidar_scale
      parts.append(nn.relu(nn.Dense(self.lidar_features)(y)))
    if not parts:
      raise ValueError("FusionQNet needs an 'image' or a 'lidar' observation")
    h = nn.relu(nn.Dense(self.hidden)(jnp.concatenate(parts, axis=-1)))
    return nn.Dense(self.num_actions)(h)
