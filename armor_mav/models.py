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

Weight files are ``torch.save`` dicts of plain tensors and strings, read back with
``torch.load(weights_only=True)``; each has a JSON record beside it (``NAME.json``) whose ``architecture``
must agree with the file and whose ``sha256`` must match its bytes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from armor_mav import observation as oc

LATENT_DIM = 20
FORMAT = "armor-mav-weights/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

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
    which 400k PPO steps did not manage (it drifted 6.8 m under GPS spoofing while being given the
    bias); given both, it still leaned on the spoofed O_t (3.6-4.7 m drift). The decoder still
    reconstructs s_t.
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
            b0 = oc.OBS_DIM + oc.BIAS_SLICE.start
            s = torch.cat([s[..., :oc.OBS_DIM] - s[..., b0:b0 + oc.OBS_DIM], s[..., oc.OBS_DIM:]], dim=-1)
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
        d = torch.cat([d[..., :8], torch.remainder(d[..., 8:9] + torch.pi, 2 * torch.pi) - torch.pi, d[..., 9:]], -1)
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


DT = 1.0 / oc.CONTROL_HZ
_V_TO_P = float(DT * oc.OBS_SCALE[3] / oc.OBS_SCALE[0])  # scaled velocity x dt -> scaled position


# TrackingStudent's lagged actions: a_{t-1-l}. The true velocity is a near-linear function of the last
# half second of actions (the autopilot tracks a setpoint offset the action sets): measured on teacher
# flights, these lags explain R^2 = 0.99 of it (residual 0.05 m/s), a_{t-1} alone 0.87-0.90.
ACTION_LAGS = (0, 2, 5, 9, 14)
MAX_LAG = max(ACTION_LAGS)


def unexplained_motion(x, delta_gain: float):
    """See :meth:`TrackingStudent.unexplained`; works on torch tensors and numpy arrays alike."""
    dp = x[..., 12:15] / delta_gain
    v_mean = x[..., 3:6] - 0.5 * x[..., 15:18] / delta_gain
    return dp - _V_TO_P * v_mean


class TrackingStudent(nn.Module):
    """Student that estimates the privileged vector X_t from the history and reads its latent through
    a frozen copy of the teacher's encoder: l = teacher(O_t, X_hat_t).

    The GPS position offset in X_hat is not a head output but a running sum B_t = B_{t-1} + dB_t, with
    dB_t = gate(h) * (position change the reported velocity does not explain) + rate(h) * dt (with
    ``integrate_velocity`` also + gate_i(h) * V_hat_t * dt, V_hat_t the velocity-offset part of X_hat). An
    offset that stopped growing is then held exactly, however long ago it began, which a plain LSTM
    did not manage (its estimate of a 15 m drift saturated near 4 m and decayed; RESULTS.md). The other
    components of X_hat (masks, velocity / attitude biases, attack times) come from a linear head on h.
    With ``action_lags`` a linear path from the step input and the actions of the last half second
    (``ACTION_LAGS``) adds to X_hat: the velocity the actions explain, against the one reported. With
    ``gps_velocity`` (needs ``action_lags``) a head estimates the GPS part of the velocity offset from h and
    that path, and B grows by it (ungated: a GPS offset is the integral of its velocity offset). With
    ``attack_gate`` X_hat is scaled by a learned gate in [0, 1]: the teacher, trained on X_t = 0 exactly
    without attack, flies imprecisely on small non-zero estimates (0.7-0.9 m off the goal).
    State: (h, c, B[, last actions]). Input per step as :class:`StudentLSTM` with ``use_action``.
    """

    def __init__(self, hidden: int = 64, latent: int = LATENT_DIM, delta_gain: float = 10.0,
                 teacher_hidden: int = 128, integrate_velocity: bool = False, action_lags: int = 0,
                 gps_velocity: bool = False, attack_gate: bool = False) -> None:
        super().__init__()
        self.hidden, self.latent, self.delta_gain, self.teacher_hidden = hidden, latent, delta_gain, teacher_hidden
        self.integrate_velocity = integrate_velocity
        self.action_lags = action_lags
        self.gps_velocity = gps_velocity
        self.attack_gate = attack_gate
        self.use_action = True
        self.in_dim = 2 * oc.OBS_DIM + oc.ACTION_DIM
        self.inp = nn.Sequential(nn.Linear(self.in_dim, hidden), nn.ELU())
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.priv = nn.Linear(hidden, oc.PRIV_DIM)          # X_hat_t in PRIV_SCALE units
        self.offset_gate = nn.Linear(hidden, 3)  # how much of the unexplained jump to take as offset
        self.offset_rate = nn.Linear(hidden, 3)  # the offset's growth rate (m/s)
        nn.init.zeros_(self.offset_rate.weight)  # start from "no growth": a random sum would run away
        nn.init.zeros_(self.offset_rate.bias)
        if integrate_velocity:  # B also grows by gate_i(h) * V_hat_t * dt, V_hat the velocity-offset estimate
            self.integrate_gate = nn.Linear(hidden, 3)
            nn.init.zeros_(self.integrate_gate.weight)
            nn.init.constant_(self.integrate_gate.bias, 2.0)  # mostly open: a GPS velocity offset moves the position
        if action_lags:  # a linear path from [step input, a_{t-1-l} for l in ACTION_LAGS] into X_hat
            self.priv_skip = nn.Linear(self.in_dim + oc.ACTION_DIM * len(ACTION_LAGS), oc.PRIV_DIM)
            nn.init.zeros_(self.priv_skip.weight)
            nn.init.zeros_(self.priv_skip.bias)
        if gps_velocity:  # the GPS part of the velocity offset (from h and the skip input); B grows by it * dt
            self.gps_vel = nn.Linear(hidden + self.in_dim + oc.ACTION_DIM * len(ACTION_LAGS), 3)
            nn.init.zeros_(self.gps_vel.weight)
            nn.init.zeros_(self.gps_vel.bias)
        if attack_gate:  # X_hat is scaled by sigmoid(gate(h)): shut, the teacher sees the exact no-attack X_t = 0
            self.x_gate = nn.Linear(hidden, 1)
        self.attack = nn.Linear(hidden, N_CLASSES)
        self.teacher = TeacherVAE(teacher_hidden, latent, corrected=True)
        self.teacher.requires_grad_(False)

    def step_input(self, obs: torch.Tensor, prev_obs: torch.Tensor,
                   prev_action: torch.Tensor | None = None) -> torch.Tensor:
        return StudentLSTM.step_input(self, obs, prev_obs, prev_action)

    def unexplained(self, x: torch.Tensor) -> torch.Tensor:
        """The position change the reported velocity does not explain, (dp - dt * mean(v_t, v_t-1)), in
        OBS_SCALE units, from a step input: near zero while the estimate is consistent, the jump itself
        when a spoofed position steps (a stair step, an attack that starts or stops)."""
        return unexplained_motion(x, self.delta_gain)

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, ...] | None = None):
        """x: [B, T, 27] step inputs; state (h, c, B) or None. Returns the heads [B, T, .] and the new state."""
        lstm_state, b0 = (None, torch.zeros(x.shape[0], 3)) if state is None else ((state[0], state[1]), state[2])
        h, (hn, cn) = self.lstm(self.inp(x), lstm_state)
        step = (torch.sigmoid(self.offset_gate(h)) * self.unexplained(x)
                + self.offset_rate(h) * (DT / OBS_SCALE_T[:3]))
        k = oc.BIAS_SLICE.start
        xp = self.priv(h)
        extra: tuple[torch.Tensor, ...] = ()
        if self.action_lags:
            a = x[..., -oc.ACTION_DIM:]  # a_{t-1} at every step; keep the last MAX_LAG of them in the state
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
        if self.integrate_velocity:
            step = step + torch.sigmoid(self.integrate_gate(h)) * xp[..., k + 3:k + 6] * _V_TO_P
        offset = b0[:, None] + torch.cumsum(step, dim=1)
        xp = torch.cat([xp[..., :k], offset, xp[..., k + 3:]], dim=-1)
        if self.attack_gate:
            xp = torch.sigmoid(self.x_gate(h)) * xp
        obs_s = x[..., :oc.OBS_DIM]
        mu, logvar = self.teacher.encode(torch.cat([obs_s, xp], dim=-1))
        out = {"mu": mu, "logvar": logvar, "features": TeacherVAE.features(mu, logvar), "attack": self.attack(h),
               "recon": obs_s - xp[..., k:k + oc.OBS_DIM], "priv": xp}
        if self.gps_velocity:
            out["gps_vel"] = gps_vel
        if self.attack_gate:
            out["offset"] = offset  # the running sum itself, behind the gate (trained against the true offset)
        return out, (hn, cn, offset[:, -1], *extra)

    def arch(self) -> dict:
        a = {"hidden": self.hidden, "latent": self.latent, "delta_gain": self.delta_gain,
             "teacher_hidden": self.teacher_hidden}
        if self.integrate_velocity:
            a["integrate_velocity"] = True
        if self.action_lags:
            a["action_lags"] = self.action_lags
        if self.gps_velocity:
            a["gps_velocity"] = True
        if self.attack_gate:
            a["attack_gate"] = True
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


# ----------------------------------------------------------------------------- weight files
def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def architecture(modules: dict[str, nn.Module]) -> dict:
    return {k: {"class": type(m).__name__, **m.arch()} for k, m in modules.items()}


def save_weights(path: str | Path, name: str, modules: dict[str, nn.Module], record: dict) -> dict:
    """Write ``path`` (.pt) and its JSON record ``path.with_suffix('.json')``; returns the record."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "name": name, "architecture": json.dumps(architecture(modules), sort_keys=True),
               "state": {k: {p: t.detach().cpu().clone() for p, t in m.state_dict().items()}
                         for k, m in modules.items()}}
    torch.save(payload, path)
    rec = {"name": name, "format": FORMAT, "file": path.name, "sha256": sha256(path),
           "architecture": architecture(modules), **record}
    path.with_suffix(".json").write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n")
    return rec


def load_weights(path: str | Path, check_record: bool = True) -> tuple[dict[str, nn.Module], dict]:
    """Load a weight file into fresh modules; raise ValueError (one line) if anything disagrees."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"weight file {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt, truncated, or not a torch file
        raise ValueError(f"weight file {path.name} is corrupt or not a torch weight file "
                         f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"weight file {path.name} is not an {FORMAT} file")
    arch = json.loads(payload["architecture"])
    record: dict = {}
    if check_record:
        rpath = path.with_suffix(".json")
        if not rpath.is_file():
            raise ValueError(f"weight file {path.name} has no JSON record {rpath.name}")
        try:
            record = json.loads(rpath.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"JSON record {rpath.name} is not valid JSON: {e}") from None
        if record.get("architecture") != arch:
            raise ValueError(f"JSON record {rpath.name} does not match {path.name}: architecture differs")
        if record.get("sha256") != sha256(path):
            raise ValueError(f"JSON record {rpath.name} does not match {path.name}: sha256 differs")
    modules: dict[str, nn.Module] = {}
    for key, spec in arch.items():
        spec = dict(spec)
        cls = MODULES.get(spec.pop("class"))
        if cls is None or key not in payload["state"]:
            raise ValueError(f"weight file {path.name}: unknown or missing module {key!r}")
        m = cls(**spec)
        state = payload["state"][key]
        expected = m.state_dict()
        if set(state) != set(expected):
            raise ValueError(f"weight file {path.name}: module {key} has tensors {sorted(set(state) ^ set(expected))} "
                             "that do not match its architecture")
        for p, t in state.items():
            if tuple(t.shape) != tuple(expected[p].shape):
                raise ValueError(f"weight file {path.name}: {key}.{p} has shape {tuple(t.shape)}, "
                                 f"architecture needs {tuple(expected[p].shape)}")
        m.load_state_dict(state)
        m.eval()
        modules[key] = m
    return modules, record


def as_tensor(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32))
