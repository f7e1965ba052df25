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


def _policy_np(q, eta):
  """pi ∝ exp(eta q) in float64, with tie-uniform limits."""
  if np.isinf(eta):
    ext = q.max() if eta > 0 else q.min()
    ties = (q == ext).astype(np.float64)
    return ties / ties.sum()
  z = eta * q
  p = np.exp(z - z.max())
  return p / p.sum()


def maxpain_behaviour_np(q_plus, q_minus, eta_plus: float, eta_minus: float):
  """float64 w pi+ + (1 - w) ¬pi- per state: pi+ ∝ exp(eta+ Q+), ¬pi- ∝ exp(-eta- Q-),
  w = 1[MM_eta+ Q+ >= |MM_eta- Q-|]. Returns (pi [S, A], w [S])."""
  w = (mellowmax_np(q_plus, eta_plus) >= np.abs(mellowmax_np(q_minus, eta_minus))).astype(float)
  pi = np.array([wi * _policy_np(qp, eta_plus) + (1 - wi) * _policy_np(qm, -eta_minus)
                 for wi, qp, qm in zip(w, np.asarray(q_plus, np.float64),
                                       np.asarray(q_minus, np.float64))])
  return pi, w


def absorption_np(transitions, rewards, absorbing, start, pi):
  """Expected steps to absorption from `start` and the expected negative-reward steps on the
  way, by the absorbing chain's fundamental matrix N = (I - P_TT)^-1 over the transient
  states T (the policy must reach an absorbing state with probability 1)."""
  p = np.einsum("sa,sat->st", pi, np.asarray(transitions, np.float64))
  bump = np.einsum("sa,sat->s", pi, np.asarray(transitions, np.float64) * (np.asarray(rewards) < 0))
  t = np.flatnonzero(~np.asarray(absorbing, bool))
  n = np.linalg.inv(np.eye(len(t)) - p[np.ix_(t, t)])
  row = n[np.searchsorted(t, int(start))]
  return row.sum(), row @ bump[t]


def tabular_learning_np(next_state, rewards_sa, absorbing, start, method, eta, alpha, gamma,
                        epsilon, uniforms, max_episode_steps):
  """Plain-Python float64 loop of the tabular learner (softdmp_jax.tabular.learning), one
  agent, consuming the given uniforms [T, 4]. eta/alpha/gamma are sequences over modules
  (1 for "sql", [plus, minus] for the MaxPain methods). Returns (Q [M, S, A], episodes) with
  episodes a list of (length, return, success)."""
  n_s, n_a = next_state.shape
  m = 1 if method == "sql" else 2
  q = np.zeros((m, n_s, n_a))
  s, ep_len, ep_ret, episodes = int(start), 0, 0.0, []
  for u_explore, u_policy, u_disc, _ in np.asarray(uniforms, np.float64):
    if method == "sql":
      probs = _policy_np(q[0, s], abs(eta[0]))
    else:
      w = float(mellowmax_np(q[0, s], eta[0]) >= abs(mellowmax_np(q[1, s], eta[1])))
      probs = w * _policy_np(q[0, s], eta[0]) + (1 - w) * _policy_np(q[1, s], -eta[1])
    if u_explore < epsilon:
      a = min(int(np.floor(u_explore / epsilon * n_a)), n_a - 1)
    else:
      a = min(int(np.sum(np.cumsum(probs) < u_policy * probs.sum())), n_a - 1)
    s2, r = int(next_state[s, a]), float(rewards_sa[s, a])
    terminal = bool(absorbing[s2])
    r_m = [r] if method == "sql" else [max(r, 0.0), min(r, 0.0)]
    mask = [1.0] * m
    if method == "softdmp_sep":
      p_plus, p_minus = _policy_np(q[0, s], eta[0])[a], _policy_np(q[1, s], eta[1])[a]
      d = 0.5 if p_plus + p_minus == 0 else p_minus / (p_plus + p_minus)
      neg = float(u_disc < d)
      mask = [1.0 - neg, neg]
    for i in range(m):
      y = r_m[i] + gamma[i] * (1.0 - terminal) * mellowmax_np(q[i, s2], eta[i])
      q[i, s, a] += mask[i] * alpha[i] * (y - q[i, s, a])
    ep_len, ep_ret = ep_len + 1, ep_ret + r
    if terminal or ep_len >= max_episode_steps:
      episodes.append((ep_len, ep_ret, terminal))
      s, ep_len, ep_ret = int(start), 0, 0.0
    else:
      s = s2
  return q, episodes
