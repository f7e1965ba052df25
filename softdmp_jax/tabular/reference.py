"""Independent float64 NumPy references (used by the tests and as the benchmark baselines)."""
from __future__ import annotations

import numpy as np


def mellowmax_np(q: np.ndarray, eta: float, axis: int = -1) -> np.ndarray:
  """MM_eta q in float64 by the textbook max-shifted log-mean-exp, with the exact limits."""
  q = np.asarray(q, np.float64)
  if eta == np.inf:
    return q.max(axis)
  if eta == -np.inf:
    return q.min(axis)
  if eta == 0:
    return q.mean(axis)
  z = eta * q
  m = z.max(axis, keepdims=True)
  lme = np.log(np.mean(np.exp(z - m), axis=axis)) + np.squeeze(m, axis)
  return lme / eta


def q_value_iteration_np(transitions, rewards, absorbing, eta: float, gamma: float,
                         tol: float = 1e-6, max_iters: int = 10_000):
  """Dense float64 soft QVI for one eta; returns (Q, V, iterations)."""
  p = np.asarray(transitions, np.float64)
  r_sa = np.einsum("sat,sat->sa", p, np.asarray(rewards, np.float64))
  absorbing = np.asarray(absorbing, bool)
  q = np.zeros_like(r_sa)
  for it in range(1, max_iters + 1):
    v = np.where(absorbing, 0.0, mellowmax_np(q, eta))
    q_new = r_sa + gamma * p @ v
    done = np.max(np.abs(q_new - q)) <= tol
    q = q_new
    if done:
      break
  return q, np.where(absorbing, 0.0, mellowmax_np(q, eta)), it
