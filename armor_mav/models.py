"""ARMOR's networks and their weight files.

- :class:`TeacherVAE` - stage I encoder on s_t = <O_t, X_t>: latent (mu, sigma), attack-type and
  reconstruction heads.
- :class:`StudentLSTM` - stage II temporal VAE over the observation history (a stateful LSTM carried
  across the flight), heads latent, attack type and reconstruction of the true (unspoofed) O_t.
- :class:`TrackingStudent` - the stage II student that estimates X_t (its GPS offset as a running sum) and
  reads its latent through a frozen copy of the teacher's encoder.
- :class:`Policy` - the PPO actor's mean: an MLP from its input (latent (mu, sigma), or scaled O_t for the
  baselines) to an action in [-1, 1]^3.
- :class:`SafetyCritic` - HRP's classifier: probability of an unsafe event within a short horizon.
- :class:`ObsBody` - baseline-RL's feature MLP on scaled O_t.

Each class's ``arch()`` is the keyword arguments that rebuild it; the weight files that store them are
read and written by :mod:`armor_mav.weight_files` (its functions are also importable from here).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from armor_mav import inference
from armor_mav import observation as oc
from armor_mav.evidence import N_EVIDENCE_FEATURES
from armor_mav.weight_files import (  # noqa: F401  (re-exported: the weight-file names stay importable from here)
    FORMAT,
    WEIGHTS_DIR,
    architecture,
    load_weights,
    save_weights,
    sha256,
)

LATENT_DIM = 20

OBS_SCALE_T = torch.as_tensor(oc.OBS_SCALE)
PRIV_SCALE_T = torch.as_tensor(oc.PRIV_SCALE)
N_CLASSES = len(oc.ATTACK_CLASSES)


def scale_obs(obs: torch.Tensor) -> torch.Tensor:
    """O_t (raw SI units) -> network units."""
    return obs / OBS_SCALE_T


def scale_state(obs: torch.Tensor, priv: torch.Tensor) -> torch.Tensor:
    """s_t = <O_t, X_t> in network units (teacher input)."""
    return torch.cat([obs / OBS_SCALE_T, priv / PRIV_SCALE_T], dim=-1)


def _mlp(sizes: list[int], act: type[nn.Module] = nn.ELU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


class TeacherVAE(nn.Module):
    """Multi-head VAE teacher: s_t -> (mu, logvar), attack logits (from mu), reconstruction of s_t.

    With ``corrected`` the encoder reads O_t minus the injected bias X_t carries in place of O_t (with
    X_t that is the same information as s_t): the teacher then need not learn the subtraction by RL,
    which PPO did not manage (it kept drifting under GPS spoofing while being given the bias; given
    both, it still leaned on the spoofed O_t; training/README.md). The decoder still reconstructs s_t.
    """

    def __init__(self, hidden: int = 128, latent: int = LATENT_DIM, corrected: bool = False) -> None:
        super().__init__()
        self.in_dim = oc.OBS_DIM + oc.PRIV_DIM
        self.hidden, self.latent, self.corrected = hidden, latent, corrected
        self.body = _mlp([self.in_dim, hidden, hidden])
        self.body.append(nn.ELU())
        self.mu = nn.Linear(hidden, latent)
        self.logvar = nn.Linear(hidden, latent)
        self.attack = nn.Linear(latent, N_CLASSES)
        self.decoder = _mlp([latent, hidden, self.in_dim])

    def encode(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.corrected:  # scaled O_t minus the scaled bias block of X_t (both in OBS_SCALE units)
            obs, priv = s[..., :oc.OBS_DIM], s[..., oc.OBS_DIM:]
            s = torch.cat([obs - priv[..., oc.BIAS_SLICE], priv], dim=-1)
        h = self.body(s)
        return self.mu(h), self.logvar(h).clamp(-8.0, 4.0)

    @staticmethod
    def features(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """The policy's input l = (mu, sigma)."""
        return torch.cat([mu, torch.exp(0.5 * logvar)], dim=-1)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.features(*self.encode(s))

    def losses(self, s: torch.Tensor, label: torch.Tensor, kl_weight: float) -> dict[str, torch.Tensor]:
        """recon + KL + attack-classification terms for a batch of scaled states and multi-hot labels."""
        mu, logvar = self.encode(s)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        recon = nn.functional.mse_loss(self.decoder(z), s)
        kl = -0.5 * torch.mean(torch.sum(1 + logvar - mu.pow(2) - logvar.exp(), dim=-1))
        attack = nn.functional.binary_cross_entropy_with_logits(self.attack(mu), label)
        return {"recon": recon, "kl": kl_weight * kl, "attack": attack}

    def arch(self) -> dict:
        a = {"hidden": self.hidden, "latent": self.latent}
        if self.corrected:
            a["corrected"] = True
        return a


class StudentLSTM(nn.Module):
    """Temporal VAE student over the observation history.

    Input per step: [O_t, delta_gain * (O_t - O_{t-1})] (OBS_SCALE-scaled), and with ``use_action`` the
    controller's own previous action a_{t-1} (what it commanded explains part of the motion it sees).
    """

    def __init__(self, hidden: int = 128, latent: int = LATENT_DIM, delta_gain: float = 10.0,
                 use_action: bool = False) -> None:
        super().__init__()
        self.hidden, self.latent, self.delta_gain, self.use_action = hidden, latent, delta_gain, use_action
        self.in_dim = 2 * oc.OBS_DIM + (oc.ACTION_DIM if use_action else 0)
        self.inp = nn.Sequential(nn.Linear(self.in_dim, hidden), nn.ELU())
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.mu = nn.Linear(hidden, latent)
        self.logvar = nn.Linear(hidden, latent)
        self.attack = nn.Linear(hidden, N_CLASSES)
        self.recon = nn.Linear(hidden, oc.OBS_DIM)

    def step_input(self, obs: torch.Tensor, prev_obs: torch.Tensor,
                   prev_action: torch.Tensor | None = None) -> torch.Tensor:
        """Per-step input from raw O_t, O_{t-1} ([..., 12]) and the previous action ([..., 3])."""
        d = obs - prev_obs
        y = oc.OBS_YAW  # the yaw difference wrapped to [-pi, pi)
        d_yaw = torch.remainder(d[..., y:y + 1] + torch.pi, 2 * torch.pi) - torch.pi
        d = torch.cat([d[..., :y], d_yaw, d[..., y + 1:]], -1)
        parts = [scale_obs(obs), self.delta_gain * scale_obs(d)]
        if self.use_action:
            parts.append(torch.zeros(*obs.shape[:-1], oc.ACTION_DIM) if prev_action is None else prev_action)
        return torch.cat(parts, dim=-1)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None):
        """x: [B, T, 24] step inputs. Returns dict of heads [B, T, .] and the new LSTM state."""
        h, state = self.lstm(self.inp(x), state)
        mu, logvar = self.mu(h), self.logvar(h).clamp(-8.0, 4.0)
        out = {"mu": mu, "logvar": logvar, "features": TeacherVAE.features(mu, logvar),
               "attack": self.attack(h), "recon": self.recon(h)}
        return out, state

    def arch(self) -> dict:
        return {"hidden": self.hidden, "latent": self.latent, "delta_gain": self.delta_gain,
                "use_action": self.use_action}


# The step-input layout, TrackingStudent's action lags and the unexplained-motion formula live in the torch-free
# armor_mav.inference (the numpy controllers need them without torch); re-exported here for the torch side.
DT, _V_TO_P = inference.DT, inference._V_TO_P
STEP_OBS, STEP_DELTA, STEP_ACTION = inference.STEP_OBS, inference.STEP_DELTA, inference.STEP_ACTION
STEP_EVIDENCE, FLOW_RESIDUAL = inference.STEP_EVIDENCE, inference.FLOW_RESIDUAL
ACTION_LAGS, MAX_LAG = inference.ACTION_LAGS, inference.MAX_LAG
unexplained_motion = inference.unexplained_motion


class TrackingStudent(nn.Module):
    """Student that estimates the privileged vector X_t from the history and reads its latent through
    a frozen copy of the teacher's encoder: l = teacher(O_t, X_hat_t).

    The GPS position offset in X_hat is not a head output but a running sum B_t = B_{t-1} + dB_t, with
    dB_t = gate(h) * (position change the reported velocity does not explain) + rate(h) * dt. An
    offset that stopped growing is then held exactly, however long ago it began, which a plain LSTM
    did not manage (its estimate of a long drift saturated and decayed; training/README.md). The other
    components of X_hat (masks, velocity / attitude biases, attack times) come from a linear head on h.
    With ``lagged_actions`` a linear path from the step input and the actions of the last half second
    (``ACTION_LAGS``) adds to X_hat: the velocity the actions explain, against the one reported. With
    ``gps_velocity`` (needs ``lagged_actions``) a head estimates the GPS part of the velocity offset from h
    and that path, and B grows by it (ungated: a GPS offset is the integral of its velocity offset). With
    ``attack_gate`` X_hat is scaled by a learned gate in [0, 1]: the teacher, trained on X_t = 0 exactly
    without attack, flies imprecisely on small non-zero estimates.
    With ``evidence`` the step input also carries the E_t features (:func:`armor_mav.evidence.evidence_features`:
    the estimate against flow, GPS velocity, magnetometer and the EKF's own checks); they reach h, the linear path
    and the GPS velocity head, and B also integrates the estimated-minus-flow velocity through a learned gate
    (``flow_gate``, per axis): under a spoof the estimator follows, that residual is the offset's growth rate, so
    the network only has to learn when to integrate it.
    State: (h, c, B[, last actions]). Input per step as :class:`StudentLSTM` with ``use_action``.
    """

    def __init__(self, hidden: int = 64, latent: int = LATENT_DIM, delta_gain: float = 10.0,
                 teacher_hidden: int = 128, lagged_actions: bool = False, gps_velocity: bool = False,
                 attack_gate: bool = False, evidence: bool = False) -> None:
        super().__init__()
        if gps_velocity and not lagged_actions:
            raise ValueError("TrackingStudent: gps_velocity needs lagged_actions (its head reads the lagged actions)")
        self.hidden, self.latent, self.delta_gain, self.teacher_hidden = hidden, latent, delta_gain, teacher_hidden
        self.lagged_actions = lagged_actions
        self.gps_velocity = gps_velocity
        self.attack_gate = attack_gate
        self.use_action = True
        self.evidence = evidence
        self.in_dim = 2 * oc.OBS_DIM + oc.ACTION_DIM + (N_EVIDENCE_FEATURES if evidence else 0)
        self.inp = nn.Sequential(nn.Linear(self.in_dim, hidden), nn.ELU())
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.priv = nn.Linear(hidden, oc.PRIV_DIM)          # X_hat_t in PRIV_SCALE units
        self.offset_gate = nn.Linear(hidden, 3)  # how much of the unexplained jump to take as offset
        self.offset_rate = nn.Linear(hidden, 3)  # the offset's growth rate (m/s)
        nn.init.zeros_(self.offset_rate.weight)  # start from "no growth": a random sum would run away
        nn.init.zeros_(self.offset_rate.bias)
        if lagged_actions:  # a linear path from [step input, a_{t-1-l} for l in ACTION_LAGS] into X_hat
            self.priv_skip = nn.Linear(self.in_dim + oc.ACTION_DIM * len(ACTION_LAGS), oc.PRIV_DIM)
            nn.init.zeros_(self.priv_skip.weight)
            nn.init.zeros_(self.priv_skip.bias)
        if gps_velocity:  # the GPS part of the velocity offset (from h and the skip input); B grows by it * dt
            self.gps_vel = nn.Linear(hidden + self.in_dim + oc.ACTION_DIM * len(ACTION_LAGS), 3)
            nn.init.zeros_(self.gps_vel.weight)
            nn.init.zeros_(self.gps_vel.bias)
        if attack_gate:  # X_hat is scaled by sigmoid(gate(h)): shut, the teacher sees the exact no-attack X_t = 0
            self.x_gate = nn.Linear(hidden, 1)
        if evidence:  # B also grows by sigmoid(flow_gate(h)) * (estimated minus flow velocity): the spoof's own rate
            self.flow_gate = nn.Linear(hidden, 2)
            nn.init.zeros_(self.flow_gate.weight)
            nn.init.constant_(self.flow_gate.bias, -4.0)  # start shut: integrating flow noise would run away
        self.attack = nn.Linear(hidden, N_CLASSES)
        self.teacher = TeacherVAE(teacher_hidden, latent, corrected=True)
        self.teacher.requires_grad_(False)

    def step_input(self, obs: torch.Tensor, prev_obs: torch.Tensor,
                   prev_action: torch.Tensor | None = None, evidence: torch.Tensor | None = None) -> torch.Tensor:
        """As :meth:`StudentLSTM.step_input`; with ``evidence`` the student's E_t features
        (:func:`armor_mav.evidence.evidence_features`, [..., N_EVIDENCE_FEATURES]) are appended."""
        x = StudentLSTM.step_input(self, obs, prev_obs, prev_action)
        if not self.evidence:
            return x
        if evidence is None:
            evidence = torch.zeros(*obs.shape[:-1], N_EVIDENCE_FEATURES)
        return torch.cat([x, evidence], dim=-1)

    def unexplained(self, x: torch.Tensor) -> torch.Tensor:
        """The position change the reported velocity does not explain, (dp - dt * mean(v_t, v_t-1)), in
        OBS_SCALE units, from a step input: near zero while the estimate is consistent, the jump itself
        when a spoofed position steps (a stair step, an attack that starts or stops)."""
        return unexplained_motion(x, self.delta_gain)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, ...] | None = None):
        """x: [B, T, 27] step inputs; state (h, c, B[, last actions]) or None. Returns the heads [B, T, .]
        and the new state."""
        lstm_state, b0 = (None, torch.zeros(x.shape[0], 3)) if state is None else ((state[0], state[1]), state[2])
        h, (hn, cn) = self.lstm(self.inp(x), lstm_state)
        step = (torch.sigmoid(self.offset_gate(h)) * self.unexplained(x)
                + self.offset_rate(h) * (DT / OBS_SCALE_T[oc.OBS_POS]))
        xp = self.priv(h)
        extra: tuple[torch.Tensor, ...] = ()
        if self.lagged_actions:
            a = x[..., STEP_ACTION]  # a_{t-1} at every step; keep the last MAX_LAG of them in the state
            past = torch.zeros(x.shape[0], MAX_LAG, oc.ACTION_DIM) if state is None else state[3]
            seq = torch.cat([past, a], dim=1)
            T = x.shape[1]
            lagged = [seq[:, MAX_LAG - lag:MAX_LAG - lag + T] for lag in ACTION_LAGS]
            skip_in = torch.cat([x, *lagged], dim=-1)
            xp = xp + self.priv_skip(skip_in)
            extra = (seq[:, -MAX_LAG:],)
            if self.gps_velocity:
                gps_vel = self.gps_vel(torch.cat([h, skip_in], dim=-1))  # OBS_SCALE velocity units
                step = step + gps_vel * _V_TO_P
        if self.evidence:
            res = x[..., STEP_EVIDENCE][..., FLOW_RESIDUAL] / OBS_SCALE_T[oc.OBS_VEL][:2]  # OBS_SCALE velocity units
            flow_step = torch.sigmoid(self.flow_gate(h)) * res * _V_TO_P
            step = step + torch.cat([flow_step, torch.zeros_like(flow_step[..., :1])], dim=-1)
        offset = b0[:, None] + torch.cumsum(step, dim=1)
        xp = torch.cat([xp[..., :oc.BIAS_POS_SLICE.start], offset, xp[..., oc.BIAS_POS_SLICE.stop:]], dim=-1)
        if self.attack_gate:
            xp = torch.sigmoid(self.x_gate(h)) * xp
        obs_s = x[..., STEP_OBS]
        mu, logvar = self.teacher.encode(torch.cat([obs_s, xp], dim=-1))
        out = {"mu": mu, "logvar": logvar, "features": TeacherVAE.features(mu, logvar), "attack": self.attack(h),
               "recon": obs_s - xp[..., oc.BIAS_SLICE], "priv": xp}
        if self.gps_velocity:
            out["gps_vel"] = gps_vel
        if self.attack_gate:
            out["offset"] = offset  # the running sum itself, behind the gate (trained against the true offset)
        return out, (hn, cn, offset[:, -1], *extra)

    def arch(self) -> dict:
        a = {"hidden": self.hidden, "latent": self.latent, "delta_gain": self.delta_gain,
             "teacher_hidden": self.teacher_hidden}
        if self.lagged_actions:
            a["lagged_actions"] = True
        if self.gps_velocity:
            a["gps_velocity"] = True
        if self.attack_gate:
            a["attack_gate"] = True
        if self.evidence:
            a["evidence"] = True
        return a


class ObsBody(nn.Module):
    """baseline-RL's feature MLP on scaled O_t: the teacher encoder's shape, without privileged input,
    latent heads or auxiliary losses (so the ablation differs from ARMOR only in the encoder)."""

    def __init__(self, hidden: int = 128, out: int = 2 * LATENT_DIM) -> None:
        super().__init__()
        self.hidden, self.out = hidden, out
        self.net = _mlp([oc.OBS_DIM, hidden, hidden, out])
        self.net.append(nn.ELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def arch(self) -> dict:
        return {"hidden": self.hidden, "out": self.out}


class Policy(nn.Module):
    """Deterministic actor: the PPO policy's mean action (tanh MLP, as SB3's MlpPolicy)."""

    def __init__(self, in_dim: int, hidden: int = 64) -> None:
        super().__init__()
        self.in_dim, self.hidden = in_dim, hidden
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                 nn.Linear(hidden, oc.ACTION_DIM))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def arch(self) -> dict:
        return {"in_dim": self.in_dim, "hidden": self.hidden}


class SafetyCritic(nn.Module):
    """HRP's safety critic: logit of P(unsafe within the horizon | scaled O_t, proposed action)."""

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        self.hidden = hidden
        self.net = _mlp([oc.OBS_DIM + oc.ACTION_DIM, hidden, hidden, 1])

    def forward(self, obs_scaled: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs_scaled, action], dim=-1)).squeeze(-1)

    def arch(self) -> dict:
        return {"hidden": self.hidden}


MODULES: dict[str, type[nn.Module]] = {"TeacherVAE": TeacherVAE, "StudentLSTM": StudentLSTM,
                                       "TrackingStudent": TrackingStudent,
                                       "Policy": Policy, "SafetyCritic": SafetyCritic, "ObsBody": ObsBody}


def as_tensor(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32))
