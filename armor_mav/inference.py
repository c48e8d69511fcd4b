"""Single-step numpy inference for the deployed ARMOR networks (student + policy).

Both student kinds step here: the plain :class:`~armor_mav.models.StudentLSTM` and the shipped
:class:`~armor_mav.models.TrackingStudent` (its X_t estimate, running offset and the teacher's encoder).

The daemon steps the student once per telemetry tick with batch size one. At that size torch's
per-call overhead dominates the arithmetic; the same maths in float32 numpy takes a fraction of
that (``benchmarks/tick_latency.py`` prints both). The weights are copied out of the torch modules,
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

    def __init__(self, student: models.StudentLSTM | models.TrackingStudent) -> None:
        self.hidden, self.latent = student.hidden, student.latent
        self.delta_gain = F32(student.delta_gain)
        self.use_action = student.use_action
        self.w_in, self.b_in = _w(student.inp[0])
        lstm = student.lstm
        self.w_ih = np.ascontiguousarray(lstm.weight_ih_l0.detach().numpy().T.astype(F32))
        self.w_hh = np.ascontiguousarray(lstm.weight_hh_l0.detach().numpy().T.astype(F32))
        self.b_gate = (lstm.bias_ih_l0.detach().numpy() + lstm.bias_hh_l0.detach().numpy()).astype(F32)
        self.tracking = isinstance(student, models.TrackingStudent)
        # the heads read the same h: one matrix, split afterwards
        heads = ([student.priv, student.attack] if self.tracking
                 else [student.mu, student.logvar, student.attack, student.recon])
        ws, bs = zip(*(_w(h) for h in heads))
        self.w_heads, self.b_heads = np.concatenate(ws, axis=1), np.concatenate(bs)
        sizes = np.cumsum([h.out_features for h in heads])[:-1]
        self._split = [int(s) for s in sizes]
        if self.tracking:
            self.w_gate, self.b_gate_off = _w(student.offset_gate)
            self.w_rate, self.b_rate = _w(student.offset_rate)
            self.rate_to_step = (models.DT / oc.OBS_SCALE[oc.OBS_POS]).astype(F32)
            self.lagged_actions = student.lagged_actions
            if self.lagged_actions:
                self.w_skip, self.b_skip = _w(student.priv_skip)
            self.gps_velocity = student.gps_velocity
            self.attack_gate = student.attack_gate
            if self.attack_gate:
                self.w_xg, self.b_xg = _w(student.x_gate)
            if self.gps_velocity:
                w, self.b_gv = _w(student.gps_vel)
                self.w_gv_h, self.w_gv_x = w[:self.hidden], w[self.hidden:]
            self.teacher = NumpyTeacherEncoder(student.teacher)
        self.reset()

    def reset(self) -> None:
        self.h = np.zeros(self.hidden, F32)
        self.c = np.zeros(self.hidden, F32)
        self.offset = np.zeros(3, F32)  # TrackingStudent's running GPS-offset estimate B_t
        self.past_actions = np.zeros((models.MAX_LAG, oc.ACTION_DIM), F32)  # and its last actions, oldest first
        self.prev: np.ndarray | None = None

    def step(self, obs: np.ndarray, prev_action: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Advance one control step with raw O_t [12] (float32) and the last action; returns the heads."""
        obs = np.array(obs, F32)  # a copy: kept as O_{t-1}, so a caller may reuse its array
        prev = obs if self.prev is None else self.prev
        d = obs - prev
        d[oc.OBS_YAW] = np.remainder(d[oc.OBS_YAW] + _PI, _TWO_PI) - _PI  # yaw difference wrapped as in step_input
        parts = [obs * _INV_SCALE, self.delta_gain * (d * _INV_SCALE)]
        if self.use_action:
            parts.append(np.zeros(oc.ACTION_DIM, F32) if prev_action is None else np.asarray(prev_action, F32))
        x_in = np.concatenate(parts)
        x = _elu(x_in @ self.w_in + self.b_in)
        g = x @ self.w_ih + self.h @ self.w_hh + self.b_gate
        H = self.hidden
        i, f = _sigmoid(g[:H]), _sigmoid(g[H:2 * H])
        cell, out_gate = np.tanh(g[2 * H:3 * H]), _sigmoid(g[3 * H:])
        self.c = f * self.c + i * cell
        self.h = out_gate * np.tanh(self.c)
        self.prev = obs
        if self.tracking:
            return self._tracking_heads(parts[0], x_in)
        mu, logvar, attack, recon = np.split(self.h @ self.w_heads + self.b_heads, self._split)
        logvar = np.clip(logvar, F32(-8.0), F32(4.0))
        sigma = np.exp(F32(0.5) * logvar)
        return {"mu": mu, "logvar": logvar, "sigma": sigma, "features": np.concatenate([mu, sigma]),
                "attack": attack, "recon": recon}


    def _tracking_heads(self, obs_s: np.ndarray, x_in: np.ndarray) -> dict[str, np.ndarray]:
        """TrackingStudent: X_hat from h with the running offset in place, then the teacher's encoder."""
        gate = _sigmoid(self.h @ self.w_gate + self.b_gate_off)
        rate = self.h @ self.w_rate + self.b_rate
        step = gate * models.unexplained_motion(x_in, self.delta_gain) + rate * self.rate_to_step
        xp, attack = np.split(self.h @ self.w_heads + self.b_heads, self._split)
        if self.lagged_actions:
            seq = np.concatenate([self.past_actions, x_in[None, models.STEP_ACTION]])
            lagged = [seq[models.MAX_LAG - lag] for lag in models.ACTION_LAGS]
            skip_in = np.concatenate([x_in, *lagged])
            xp = xp + skip_in @ self.w_skip + self.b_skip
            self.past_actions = seq[1:]
            if self.gps_velocity:
                step = step + (self.h @ self.w_gv_h + skip_in @ self.w_gv_x + self.b_gv) * F32(models._V_TO_P)
        self.offset = self.offset + step
        xp[oc.BIAS_POS_SLICE] = self.offset
        if self.attack_gate:
            xp = _sigmoid(self.h @ self.w_xg + self.b_xg) * xp
        mu, logvar = self.teacher(obs_s, xp)
        sigma = np.exp(F32(0.5) * logvar)
        return {"mu": mu, "logvar": logvar, "sigma": sigma, "features": np.concatenate([mu, sigma]),
                "attack": attack, "recon": obs_s - xp[oc.BIAS_SLICE], "priv": xp}


class NumpyTeacherEncoder:
    """The (corrected) teacher's encoder s_t -> (mu, logvar) in numpy, for :class:`models.TrackingStudent`."""

    def __init__(self, teacher: models.TeacherVAE) -> None:
        if not teacher.corrected:
            raise ValueError("the numpy teacher encoder supports corrected teachers only")
        lin = [m for m in teacher.body if hasattr(m, "weight")]
        (self.w1, self.b1), (self.w2, self.b2) = (_w(m) for m in lin)
        ws, bs = zip(_w(teacher.mu), _w(teacher.logvar))
        self.w_out, self.b_out = np.concatenate(ws, axis=1), np.concatenate(bs)
        self.latent = teacher.latent

    def __call__(self, obs_s: np.ndarray, priv_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.concatenate([obs_s - priv_s[oc.BIAS_SLICE], priv_s])
        h = _elu(_elu(s @ self.w1 + self.b1) @ self.w2 + self.b2)
        mu, logvar = np.split(h @ self.w_out + self.b_out, [self.latent])
        return mu, np.clip(logvar, F32(-8.0), F32(4.0))


class NumpyPolicy:
    """The policy MLP (Linear-tanh-Linear-tanh-Linear) in numpy."""

    def __init__(self, policy: models.Policy) -> None:
        lin = [m for m in policy.net if hasattr(m, "weight")]
        (self.w1, self.b1), (self.w2, self.b2), (self.w3, self.b3) = (_w(m) for m in lin)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.tanh(np.asarray(x, F32) @ self.w1 + self.b1)
        h = np.tanh(h @ self.w2 + self.b2)
        return h @ self.w3 + self.b3
