"""Single-step numpy inference for the deployed ARMOR networks (student LSTM + policy).

The daemon steps the student once per telemetry tick with batch size one. At that size torch's
per-call overhead dominates the arithmetic (about 1.5 ms per tick on a shared core for the
LSTM, its heads and the policy); the same maths in float32 numpy takes a fraction of that
(``benchmarks/tick_latency.py`` prints both). The weights are copied out of the torch modules,
so training stays in torch; ``tests/test_inference.py`` checks both paths agree to 1e-5.

The flight path (``ArmorController``) and the replay re-run both use this module, so a replay
reproduces the logged actions exactly.
"""

from __future__ import annotations

import math

import numpy as np

from armor_mav import models
from armor_mav import observation as oc

F32 = np.float32
_INV_SCALE = (1.0 / oc.OBS_SCALE).astype(F32)
_TWO_PI = F32(2.0 * math.pi)
_PI = F32(math.pi)


def _w(linear) -> tuple[np.ndarray, np.ndarray]:
    """(W^T, b) of a torch Linear as contiguous float32 arrays (so x @ W^T + b)."""
    return (np.ascontiguousarray(linear.weight.detach().numpy().T.astype(F32)),
            linear.bias.detach().numpy().astype(F32).copy())


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return F32(0.5) * (F32(1.0) + np.tanh(F32(0.5) * x))  # no overflow for large |x|


class NumpyStudent:
    """The student LSTM stepped one observation at a time; state (h, c) and O_{t-1} kept inside."""

    def __init__(self, student: models.StudentLSTM) -> None:
        self.hidden, self.latent = student.hidden, student.latent
        self.delta_gain = F32(student.delta_gain)
        self.use_action = student.use_action
        self.w_in, self.b_in = _w(student.inp[0])
        lstm = student.lstm
        self.w_ih = np.ascontiguousarray(lstm.weight_ih_l0.detach().numpy().T.astype(F32))
        self.w_hh = np.ascontiguousarray(lstm.weight_hh_l0.detach().numpy().T.astype(F32))
        self.b_gate = (lstm.bias_ih_l0.detach().numpy() + lstm.bias_hh_l0.detach().numpy()).astype(F32)
        # the four heads read the same h: one matrix, split afterwards
        heads = [student.mu, student.logvar, student.attack, student.recon]
        ws, bs = zip(*(_w(h) for h in heads))
        self.w_heads, self.b_heads = np.concatenate(ws, axis=1), np.concatenate(bs)
        sizes = np.cumsum([h.out_features for h in heads])[:-1]
        self._split = [int(s) for s in sizes]
        self.reset()

    def reset(self) -> None:
        self.h = np.zeros(self.hidden, F32)
        self.c = np.zeros(self.hidden, F32)
        self.prev: np.ndarray | None = None

    def step(self, obs: np.ndarray, prev_action: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance one control step with raw O_t [12] (float32) and the last action; returns the heads."""
        obs = np.asarray(obs, F32)
        prev = obs if self.prev is None else self.prev
        d = obs - prev
        d[8] = np.remainder(d[8] + _PI, _TWO_PI) - _PI  # yaw difference wrapped as in step_input
        parts = [obs * _INV_SCALE, self.delta_gain * (d * _INV_SCALE)]
        if self.use_action:
            parts.append(np.zeros(oc.ACTION_DIM, F32) if prev_action is None else np.asarray(prev_action, F32))
        x = _elu(np.concatenate(parts) @ self.w_in + self.b_in)
        g = x @ self.w_ih + self.h @ self.w_hh + self.b_gate
        H = self.hidden
        i, f = _sigmoid(g[:H]), _sigmoid(g[H:2 * H])
        cell, out_gate = np.tanh(g[2 * H:3 * H]), _sigmoid(g[3 * H:])
        self.c = f * self.c + i * cell
        self.h = out_gate * np.tanh(self.c)
        self.prev = obs
        mu, logvar, attack, recon = np.split(self.h @ self.w_heads + self.b_heads, self._split)
        logvar = np.clip(logvar, F32(-8.0), F32(4.0))
        sigma = np.exp(F32(0.5) * logvar)
        return {"mu": mu, "logvar": logvar, "sigma": sigma, "features": np.concatenate([mu, sigma]),
                "attack": attack, "recon": recon}


class NumpyPolicy:
    """The policy MLP (Linear-tanh-Linear-tanh-Linear) in numpy."""

    def __init__(self, policy: models.Policy) -> None:
        lin = [m for m in policy.net if hasattr(m, "weight")]
        (self.w1, self.b1), (self.w2, self.b2), (self.w3, self.b3) = (_w(m) for m in lin)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.tanh(np.asarray(x, F32) @ self.w1 + self.b1)
        h = np.tanh(h @ self.w2 + self.b2)
        return h @ self.w3 + self.b3
