"""Single-step numpy inference for the deployed ARMOR networks (student + policy).

Both student kinds step here: the plain :class:`~armor_mav.models.StudentLSTM` and the shipped
:class:`~armor_mav.models.TrackingStudent` (its X_t estimate, running offset and the teacher's encoder).

The daemon steps the student once per telemetry tick with batch size one. At that size torch's
per-call overhead dominates the arithmetic; the same maths in float32 numpy takes a fraction of
that (``benchmarks/tick_latency.py`` prints both). The weights are copied out of the torch modules,
so training stays in torch; ``tests/test_inference.py`` checks both paths agree to 1e-5.

Every class here builds from a :class:`Net` - one network's state_dict as numpy arrays with the options it was
built with - taken either from a torch module (:meth:`Net.of`) or from a ``.npz`` weight file
(:func:`armor_mav.weight_files.load_arrays`), so a companion computer steps the shipped controllers without torch.
Both give the same float32 arrays, hence the same actions, bit for bit (``tests/test_weights_npz.py``).

The flight path (``ArmorController``) and the replay re-run both use this module, so a replay
reproduces the logged actions exactly.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from armor_mav import observation as oc
from armor_mav.evidence import N_EVIDENCE_FEATURES

F32 = np.float32
_INV_SCALE = (1.0 / oc.OBS_SCALE).astype(F32)
_OBS_SCALE = np.asarray(oc.OBS_SCALE, F32)
_PRIV_SCALE = np.asarray(oc.PRIV_SCALE, F32)
_TWO_PI = F32(2.0 * math.pi)
_PI = F32(math.pi)

DT = 1.0 / oc.CONTROL_HZ
# scaled velocity x dt -> scaled position
_V_TO_P = float(DT * oc.OBS_SCALE[oc.OBS_VEL.start] / oc.OBS_SCALE[oc.OBS_POS.start])
_BIAS_NE = slice(oc.BIAS_POS_SLICE.start, oc.BIAS_POS_SLICE.start + 2)  # X_hat's horizontal position offset

# The students' per-step input (see armor_mav.models.StudentLSTM.step_input): scaled O_t, delta_gain x the scaled
# change O_t - O_{t-1} (both in O_t's layout), then, where the student reads it, the previous action a_{t-1}.
STEP_OBS = slice(0, oc.OBS_DIM)
STEP_DELTA = slice(oc.OBS_DIM, 2 * oc.OBS_DIM)
STEP_ACTION = slice(2 * oc.OBS_DIM, 2 * oc.OBS_DIM + oc.ACTION_DIM)
STEP_EVIDENCE = slice(STEP_ACTION.stop, STEP_ACTION.stop + N_EVIDENCE_FEATURES)  # a student that reads E_t
FLOW_RESIDUAL = slice(0, 2)  # within the E_t features: estimated minus flow velocity, north and east (m/s)

# TrackingStudent's lagged actions: a_{t-1-l}. The true velocity is a near-linear function of the last
# half second of actions (the autopilot tracks a setpoint offset the action sets): measured on teacher
# flights, these lags explain nearly all of it, a_{t-1} alone markedly less (training/README.md).
ACTION_LAGS = (0, 2, 5, 9, 14)
MAX_LAG = max(ACTION_LAGS)


@dataclass(frozen=True)
class Net:
    """One network as numpy: its class name, the options that built it (``arch()``) and its state_dict arrays."""

    kind: str
    options: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(repr=False)

    @classmethod
    def of(cls, module: Any) -> Net:
        """From a torch module (its ``state_dict`` and ``arch()``)."""
        return cls(type(module).__name__, dict(module.arch()),
                   {k: v.detach().cpu().numpy() for k, v in module.state_dict().items()})

    def has(self, prefix: str) -> bool:
        return f"{prefix}.weight" in self.arrays

    def linear(self, prefix: str) -> tuple[np.ndarray, np.ndarray]:
        """(W^T, b) of Linear ``prefix`` as contiguous float32 arrays (so x @ W^T + b)."""
        w, b = self.arrays[f"{prefix}.weight"], self.arrays[f"{prefix}.bias"]
        if w.ndim != 2 or b.shape != (w.shape[0],):
            raise ValueError(f"{self.kind}: {prefix} has weight {w.shape} and bias {b.shape}")
        return np.ascontiguousarray(w.T.astype(F32)), b.astype(F32).copy()

    def linears(self, prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """The Linear layers of Sequential ``prefix``, in order."""
        pat = re.compile(rf"^{re.escape(prefix)}\.(\d+)\.weight$")
        idx = sorted(int(m.group(1)) for k in self.arrays if (m := pat.match(k)))
        return [self.linear(f"{prefix}.{i}") for i in idx]

    def sub(self, prefix: str, kind: str, options: dict[str, Any]) -> Net:
        """The sub-network whose tensors start with ``prefix.``."""
        n = len(prefix) + 1
        return Net(kind, options, {k[n:]: v for k, v in self.arrays.items() if k.startswith(prefix + ".")})


def _net(module: Any) -> Net:
    return module if isinstance(module, Net) else Net.of(module)


def scale_obs(obs: np.ndarray) -> np.ndarray:
    """O_t (raw SI units) -> network units, as :func:`armor_mav.models.scale_obs` (the same float32 division)."""
    return np.asarray(obs, F32) / _OBS_SCALE


def sigmoid(x: np.ndarray) -> np.ndarray:
    return _sigmoid(np.asarray(x, F32))


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return F32(0.5) * (F32(1.0) + np.tanh(F32(0.5) * x))  # no overflow for large |x|


class NumpyStudent:
    """The student LSTM stepped one observation at a time; state (h, c) and O_{t-1} kept inside."""

    def __init__(self, student: Any) -> None:
        """``student``: a :class:`Net` of a StudentLSTM / TrackingStudent, or the torch module itself."""
        n = _net(student)
        if n.kind not in ("StudentLSTM", "TrackingStudent"):
            raise ValueError(f"NumpyStudent steps a StudentLSTM or TrackingStudent, not {n.kind}")
        a = n.arrays
        self.tracking = n.kind == "TrackingStudent"
        self.hidden = int(a["lstm.weight_hh_l0"].shape[1])
        self.delta_gain = F32(n.options["delta_gain"])
        self.w_in, self.b_in = n.linear("inp.0")
        self.use_action = self.tracking or self.w_in.shape[0] == 2 * oc.OBS_DIM + oc.ACTION_DIM
        self.evidence = bool(n.options.get("evidence", False))  # reads the E_t features after the action
        self.w_ih = np.ascontiguousarray(a["lstm.weight_ih_l0"].T.astype(F32))
        self.w_hh = np.ascontiguousarray(a["lstm.weight_hh_l0"].T.astype(F32))
        self.b_gate = (a["lstm.bias_ih_l0"] + a["lstm.bias_hh_l0"]).astype(F32)
        # the heads read the same h: one matrix, split afterwards
        heads = [n.linear(h) for h in (("priv", "attack") if self.tracking else ("mu", "logvar", "attack", "recon"))]
        ws, bs = zip(*heads)
        self.w_heads, self.b_heads = np.concatenate(ws, axis=1), np.concatenate(bs)
        self._split = [int(s) for s in np.cumsum([len(b) for b in bs])[:-1]]
        self.latent = len(bs[0]) if not self.tracking else None
        if self.tracking:
            self.w_gate, self.b_gate_off = n.linear("offset_gate")
            self.w_rate, self.b_rate = n.linear("offset_rate")
            self.rate_to_step = (DT / oc.OBS_SCALE[oc.OBS_POS]).astype(F32)
            self.lagged_actions = n.has("priv_skip")  # the optional layers exist exactly when their option is on
            if self.lagged_actions:
                self.w_skip, self.b_skip = n.linear("priv_skip")
            self.gps_velocity = n.has("gps_vel")
            self.attack_gate = n.has("x_gate")
            if self.attack_gate:
                self.w_xg, self.b_xg = n.linear("x_gate")
            self.flow_integrator = n.has("flow_gate")
            if self.flow_integrator:
                self.w_fg, self.b_fg = n.linear("flow_gate")
                self.flow_to_step = (F32(_V_TO_P) / oc.OBS_SCALE[oc.OBS_VEL][:2]).astype(F32)
            if self.gps_velocity:
                w, self.b_gv = n.linear("gps_vel")
                self.w_gv_h, self.w_gv_x = w[:self.hidden], w[self.hidden:]
            self.teacher = NumpyTeacherEncoder(n.sub("teacher", "TeacherVAE", {"corrected": True}))
            self.latent = self.teacher.latent
        self.reset()

    def reset(self) -> None:
        self.h = np.zeros(self.hidden, F32)
        self.c = np.zeros(self.hidden, F32)
        self.offset = np.zeros(3, F32)  # TrackingStudent's running GPS-offset estimate B_t
        self.past_actions = np.zeros((MAX_LAG, oc.ACTION_DIM), F32)  # and its last actions, oldest first
        self.prev: np.ndarray | None = None

    def step(self, obs: np.ndarray, prev_action: np.ndarray | None = None,
             evidence: np.ndarray | None = None, filter_alarm: bool | None = None) -> dict[str, np.ndarray]:
        """Advance one control step with raw O_t [12] (float32), the last action and, for a student that reads
        them, the E_t features (:func:`armor_mav.evidence.evidence_features`; None: zeros); returns the heads.
        ``filter_alarm`` (TrackingStudent only): None, the student alone; otherwise an offset filter outside the
        network owns the GPS offset and has already taken it out of ``obs``, and X_hat changes before the teacher's
        encoder reads it: False (the filter suspects nothing), its horizontal position offset is zero; True (the
        filter's alarm holds), all of X_hat is zero, so the encoder sees the attack-free flight the corrected O_t
        shows. The student's own running sum B advances either way."""
        obs = np.array(obs, F32)  # a copy: kept as O_{t-1}, so a caller may reuse its array
        prev = obs if self.prev is None else self.prev
        d = obs - prev
        d[oc.OBS_YAW] = np.remainder(d[oc.OBS_YAW] + _PI, _TWO_PI) - _PI  # yaw difference wrapped as in step_input
        parts = [obs * _INV_SCALE, self.delta_gain * (d * _INV_SCALE)]
        if self.use_action:
            parts.append(np.zeros(oc.ACTION_DIM, F32) if prev_action is None else np.asarray(prev_action, F32))
        if self.evidence:
            parts.append(np.zeros(N_EVIDENCE_FEATURES, F32) if evidence is None else np.asarray(evidence, F32))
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
            return self._tracking_heads(parts[0], x_in, filter_alarm)
        mu, logvar, attack, recon = np.split(self.h @ self.w_heads + self.b_heads, self._split)
        logvar = np.clip(logvar, F32(-8.0), F32(4.0))
        sigma = np.exp(F32(0.5) * logvar)
        return {"mu": mu, "logvar": logvar, "sigma": sigma, "features": np.concatenate([mu, sigma]),
                "attack": attack, "recon": recon}


    def _tracking_heads(self, obs_s: np.ndarray, x_in: np.ndarray,
                        filter_alarm: bool | None = None) -> dict[str, np.ndarray]:
        """TrackingStudent: X_hat from h with the running offset in place, then the teacher's encoder."""
        gate = _sigmoid(self.h @ self.w_gate + self.b_gate_off)
        rate = self.h @ self.w_rate + self.b_rate
        step = gate * unexplained_motion(x_in, self.delta_gain) + rate * self.rate_to_step
        heads = self.h @ self.w_heads + self.b_heads
        xp, attack = heads[:self._split[0]], heads[self._split[0]:]
        if self.lagged_actions:
            seq = np.concatenate([self.past_actions, x_in[None, STEP_ACTION]])
            lagged = [seq[MAX_LAG - lag] for lag in ACTION_LAGS]
            skip_in = np.concatenate([x_in, *lagged])
            xp = xp + skip_in @ self.w_skip + self.b_skip
            self.past_actions = seq[1:]
            if self.gps_velocity:
                step = step + (self.h @ self.w_gv_h + skip_in @ self.w_gv_x + self.b_gv) * F32(_V_TO_P)
        if self.flow_integrator:
            res = x_in[STEP_EVIDENCE][FLOW_RESIDUAL]
            step = step + np.concatenate([_sigmoid(self.h @ self.w_fg + self.b_fg) * res * self.flow_to_step,
                                          np.zeros(1, F32)])
        self.offset = self.offset + step
        xp[oc.BIAS_POS_SLICE] = self.offset
        if self.attack_gate:
            xp = _sigmoid(self.h @ self.w_xg + self.b_xg) * xp
        if filter_alarm:
            xp[:] = 0.0
        elif filter_alarm is not None:
            xp[_BIAS_NE] = 0.0
        mu, logvar = self.teacher(obs_s, xp)
        sigma = np.exp(F32(0.5) * logvar)
        return {"mu": mu, "logvar": logvar, "sigma": sigma, "features": np.concatenate([mu, sigma]),
                "attack": attack, "recon": obs_s - xp[oc.BIAS_SLICE], "priv": xp}


class NumpyTeacherEncoder:
    """The teacher's encoder s_t -> (mu, logvar) and its attack head in numpy (corrected or plain teacher)."""

    def __init__(self, teacher: Any) -> None:
        n = _net(teacher)
        self.corrected = bool(n.options.get("corrected", False))
        (self.w1, self.b1), (self.w2, self.b2) = n.linears("body")
        ws, bs = zip(n.linear("mu"), n.linear("logvar"))
        self.w_out, self.b_out = np.concatenate(ws, axis=1), np.concatenate(bs)
        self.w_att, self.b_att = n.linear("attack")
        self.latent = len(bs[0])

    def __call__(self, obs_s: np.ndarray, priv_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scaled O_t and X_t -> (mu, logvar); a corrected teacher reads O_t minus the bias block of X_t."""
        s = np.concatenate([obs_s - priv_s[oc.BIAS_SLICE] if self.corrected else obs_s, priv_s])
        h = _elu(_elu(s @ self.w1 + self.b1) @ self.w2 + self.b2)
        out = h @ self.w_out + self.b_out
        return out[:self.latent], np.clip(out[self.latent:], F32(-8.0), F32(4.0))

    def attack(self, mu: np.ndarray) -> np.ndarray:
        return mu @ self.w_att + self.b_att

    @staticmethod
    def scale_state(obs: np.ndarray, priv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw O_t, X_t -> their network units (as :func:`armor_mav.models.scale_state`)."""
        return scale_obs(obs), np.asarray(priv, F32) / _PRIV_SCALE


class NumpyPolicy:
    """The policy MLP (Linear-tanh-Linear-tanh-Linear) in numpy."""

    def __init__(self, policy: Any) -> None:
        (self.w1, self.b1), (self.w2, self.b2), (self.w3, self.b3) = _net(policy).linears("net")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.tanh(np.asarray(x, F32) @ self.w1 + self.b1)
        h = np.tanh(h @ self.w2 + self.b2)
        return h @ self.w3 + self.b3


class NumpyObsBody:
    """baseline-RL's feature MLP on scaled O_t (Linear-ELU x 3) in numpy."""

    def __init__(self, body: Any) -> None:
        self.layers = _net(body).linears("net")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, F32)
        for w, b in self.layers:
            h = _elu(h @ w + b)
        return h


class NumpySafetyCritic:
    """HRP's safety critic in numpy: the unsafe-event logit from scaled O_t and the proposed action."""

    def __init__(self, critic: Any) -> None:
        self.layers = _net(critic).linears("net")

    def __call__(self, obs_scaled: np.ndarray, action: np.ndarray) -> F32:
        h = np.concatenate([np.asarray(obs_scaled, F32), np.asarray(action, F32)])
        for k, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if k < len(self.layers) - 1:
                h = _elu(h)
        return h[0]


_BY_KIND = {"StudentLSTM": NumpyStudent, "TrackingStudent": NumpyStudent, "TeacherVAE": NumpyTeacherEncoder,
            "Policy": NumpyPolicy, "ObsBody": NumpyObsBody, "SafetyCritic": NumpySafetyCritic}


def numpy_module(net: Net) -> Any:
    """The numpy counterpart of a network; ValueError if it has none or its arrays do not fit."""
    cls = _BY_KIND.get(net.kind)
    if cls is None:
        raise ValueError(f"no numpy implementation of module class {net.kind!r}")
    try:
        return cls(net)
    except (KeyError, ValueError) as e:
        raise ValueError(f"{net.kind} cannot be built from its arrays ({type(e).__name__}: {e})") from None


def unexplained_motion(x, delta_gain: float):
    """See :meth:`armor_mav.models.TrackingStudent.unexplained`; works on torch tensors and numpy arrays alike."""
    pos_change, vel_change = oc.sub_slice(STEP_DELTA, oc.OBS_POS), oc.sub_slice(STEP_DELTA, oc.OBS_VEL)
    dp = x[..., pos_change] / delta_gain
    v_mean = x[..., oc.sub_slice(STEP_OBS, oc.OBS_VEL)] - 0.5 * x[..., vel_change] / delta_gain
    return dp - _V_TO_P * v_mean
