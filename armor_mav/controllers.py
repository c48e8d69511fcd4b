"""The controller registry: what flies the vehicle, given O_t each control step.

    ctl = load_controller("armor")
    ctl.reset()                      # at the start of every flight
    action, info = ctl.act(obs)      # obs: float32[12] O_t; action in [-1, 1]^3
    action, info = ctl.act(obs, evidence=e)  # controllers with ``needs_evidence`` also read E_t

Names: ``armor`` (student LSTM + policy; the shipped student reads E_t as well), ``armor-ekf`` (the same
networks flying the position the classical offset filter of :mod:`armor_mav.classical` believes true: the filter
owns the GPS offset and the GPS verdict, the networks everything else), ``armor-v1`` (the earlier
student, trained in observation injection on white-noise sensors, O_t only), ``armor-teacher`` (needs
``act(obs, privileged=X_t)``),
``baseline-rl``, ``rarl``, ``hrp``, ``pid`` (the autopilot heading straight for the goal),
``pid-ekf`` (pid towards the goal plus the GPS offset a classical detector and filter estimate from E_t,
:mod:`armor_mav.classical`; without E_t it is ``pid``),
``armor-zs-gps``, ``armor-zs-gyro``. Learned controllers load their weights from
``armor_mav/weights/NAME.pt`` with torch (see :mod:`armor_mav.models`), or from its numpy copy ``NAME.npz``
without torch (``load_controller(name, fmt="npz")``; :mod:`armor_mav.inference` steps every network then).
The ARMOR family steps numpy copies of its networks either way, so both files give it the same actions bit for
bit; the torch-stepped ones (baseline-rl, rarl, hrp, armor-teacher) agree to float32 rounding.

Memory: the ARMOR student is a stateful LSTM carried across the whole flight (its state is the
history), fed O_t and O_t - O_{t-1}.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from armor_mav import inference, weight_files
from armor_mav import observation as oc
from armor_mav.classical import SpoofDetector, SpoofDetectorConfig
from armor_mav.evidence import evidence_features
from armor_mav.inference import NumpyPolicy, NumpyStudent, NumpyTeacherEncoder
from armor_mav.registry import NAMES

if TYPE_CHECKING:
    import torch

    from armor_mav import models

_WEIGHT_FILE = {"armor": "armor", "armor-ekf": "armor", "armor-v1": "armor-v1", "armor-teacher": "armor",
                "baseline-rl": "baseline-rl", "rarl": "rarl", "hrp": "hrp", "armor-zs-gps": "armor-zs-gps",
                "armor-zs-gyro": "armor-zs-gyro"}
# Controllers that step numpy copies of their networks whichever file they load: .pt and .npz give the same actions.
SAME_ON_BOTH_FORMATS = ("armor", "armor-ekf", "armor-v1", "armor-zs-gps", "armor-zs-gyro")
FORMATS = ("pt", "npz")


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


class Controller:
    """Base class: checks and cleans O_t, clips the action; subclasses implement :meth:`_act`."""

    name = "controller"
    needs_privileged = False
    needs_evidence = False  # True: act() passes E_t on (the others never see it)
    uses_torch = False  # True: _act runs torch modules (under no_grad)

    def reset(self) -> None:
        """Start of a flight: forget everything the controller carried over from the last one."""

    def act(self, obs: np.ndarray, privileged: np.ndarray | None = None,
            evidence: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (oc.OBS_DIM,):
            raise ValueError(f"observation must have shape ({oc.OBS_DIM},), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        if self.needs_evidence:
            if evidence is not None:
                evidence = np.asarray(evidence, dtype=np.float32)
                if evidence.shape != (oc.EVIDENCE_DIM,):
                    raise ValueError(f"evidence must have shape ({oc.EVIDENCE_DIM},), got {evidence.shape}")
                if not np.all(np.isfinite(evidence)):
                    evidence = np.nan_to_num(evidence, nan=0.0, posinf=0.0, neginf=0.0)
            a, info = self._act_evidence(obs, evidence)
        else:
            with _no_grad() if self.uses_torch else contextlib.nullcontext():
                a, info = self._act(obs, privileged)
        return np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0), info

    def goal_moved(self, shift_ned: np.ndarray) -> None:
        """The goal changed (next waypoint): O_t positions move by ``shift_ned`` = old goal - new goal.
        Controllers that difference successive observations re-express the previous one, so a waypoint
        switch is not mistaken for a spoofed position jump."""

    def _act(self, obs: np.ndarray, privileged: np.ndarray | None) -> tuple[np.ndarray, dict]:
        raise NotImplementedError

    def _act_evidence(self, obs: np.ndarray, evidence: np.ndarray | None) -> tuple[np.ndarray, dict]:
        raise NotImplementedError


class PidController(Controller):
    """The plain autopilot: a position setpoint straight towards the goal."""

    name = "pid"

    def _act(self, obs, privileged):
        return oc.action_towards(obs), {}


class PidEkfController(Controller):
    """The classical baseline: pid towards goal + the GPS offset estimated from E_t (:mod:`armor_mav.classical`),
    reporting its alarm as ``attack_probs`` (gps 1 while it holds) for the daemon's alerts."""

    name = "pid-ekf"
    needs_evidence = True

    def __init__(self, cfg: SpoofDetectorConfig | None = None) -> None:
        self.detector = SpoofDetector(cfg)

    def set_rate(self, hz: float) -> None:
        """Run at ``hz`` control steps a second (the detector integrates over its step)."""
        self.detector = SpoofDetector(dataclasses.replace(self.detector.cfg, dt=1.0 / hz))

    def reset(self) -> None:
        self.detector.reset()

    def goal_moved(self, shift_ned: np.ndarray) -> None:
        self.detector.goal_moved(shift_ned)

    def _act_evidence(self, obs, evidence):
        off = self.detector.step(obs, evidence)
        rel = np.asarray(obs[oc.OBS_POS], dtype=np.float64)
        rel[:2] -= off  # the estimate must reach goal + offset for the vehicle to reach the goal
        a = np.clip(-rel / oc.ACTION_SCALE, -1.0, 1.0)
        det = self.detector
        p_gps = gps_probability(det)
        probs = dict.fromkeys(oc.ATTACK_CLASSES, 0.0)
        probs["none"], probs["gps"] = 1.0 - p_gps, p_gps
        return a, {"attack_probs": probs, "offset": [float(off[0]), float(off[1]), 0.0], "cusum": det.cusum}


def gps_probability(det: SpoofDetector) -> float:
    """The detector's verdict as a GPS attack probability: 1 while its alarm holds, else at most 0.5 (the CUSUM's
    share of its threshold), so the daemon's alert (threshold above 0.5) follows the alarm."""
    return 1.0 if det.alarm else 0.5 * min(1.0, det.cusum / det.cfg.cusum_threshold)


def _no_grad() -> Any:
    import torch

    return torch.no_grad()


class _TorchOps:
    """What the torch-stepped controllers do between their networks, on tensors."""

    @staticmethod
    def scale(obs: np.ndarray) -> torch.Tensor:
        from armor_mav import models

        return models.scale_obs(models.as_tensor(obs))

    @staticmethod
    def scale_state(obs: np.ndarray, priv: np.ndarray) -> torch.Tensor:
        from armor_mav import models

        return models.scale_state(models.as_tensor(obs), models.as_tensor(priv))

    @staticmethod
    def sigmoid(x: Any) -> Any:
        import torch

        return torch.sigmoid(x)

    @staticmethod
    def exp(x: Any) -> Any:
        import torch

        return torch.exp(x)

    clip = staticmethod(lambda a: a.clamp(-1, 1))
    numpy = staticmethod(lambda a: a.numpy())


class _NumpyOps:
    """The same steps on numpy arrays (:mod:`armor_mav.inference`)."""

    scale = staticmethod(inference.scale_obs)
    sigmoid = staticmethod(inference.sigmoid)
    exp = staticmethod(np.exp)
    clip = staticmethod(lambda a: np.clip(a, -1.0, 1.0))
    numpy = staticmethod(lambda a: a)


def _ops(net: Any) -> type[_TorchOps] | type[_NumpyOps]:
    numpy_kinds = (NumpyPolicy, NumpyStudent, NumpyTeacherEncoder, inference.NumpyObsBody, inference.NumpySafetyCritic)
    return _NumpyOps if isinstance(net, numpy_kinds) else _TorchOps


class ObsPolicyController(Controller):
    """A PPO policy on scaled O_t (baseline-RL, RARL), optionally behind a feature MLP (``body``); torch modules
    or their numpy copies (:mod:`armor_mav.inference`)."""

    def __init__(self, policy: models.Policy | NumpyPolicy, name: str,
                 body: models.ObsBody | inference.NumpyObsBody | None = None) -> None:
        self.policy, self.name, self.body = policy, name, body
        self.ops = _ops(policy)
        self.uses_torch = self.ops is _TorchOps

    def _act(self, obs, privileged):
        return self.ops.numpy(obs_policy_action(self.policy, self.body, self.ops.scale(obs))), {}


def obs_policy_action(policy: Any, body: Any, x: Any) -> Any:
    """The policy's action on scaled O_t ``x`` (a tensor for torch modules, an array for numpy copies)."""
    return policy(body(x) if body is not None else x)


class TeacherController(Controller):
    """Stage I teacher encoder + policy; needs the simulator's privileged X_t."""

    name = "armor-teacher"
    needs_privileged = True

    def __init__(self, teacher: models.TeacherVAE | NumpyTeacherEncoder, policy: models.Policy | NumpyPolicy) -> None:
        self.teacher, self.policy = teacher, policy
        self.uses_torch = _ops(policy) is _TorchOps

    def _act(self, obs, privileged):
        if privileged is None:
            raise ValueError("armor-teacher needs the privileged vector X_t: act(obs, privileged=...)")
        if self.uses_torch:
            s = _TorchOps.scale_state(obs, privileged)
            mu, logvar = self.teacher.encode(s)
            probs = _TorchOps.sigmoid(self.teacher.attack(mu))
            a = self.policy(self.teacher.features(mu, logvar))
            return a.numpy(), {"mu": mu.numpy(), "sigma": _TorchOps.exp(0.5 * logvar).numpy(),
                               "attack_probs": dict(zip(oc.ATTACK_CLASSES, probs.numpy().tolist()))}
        mu, logvar = self.teacher(*NumpyTeacherEncoder.scale_state(obs, privileged))
        sigma = np.exp(np.float32(0.5) * logvar)
        probs = inference.sigmoid(self.teacher.attack(mu))
        return self.policy(np.concatenate([mu, sigma])), {
            "mu": mu, "sigma": sigma, "attack_probs": dict(zip(oc.ATTACK_CLASSES, probs.tolist()))}


class ArmorController(Controller):
    """Deployed ARMOR: the LSTM student's latent (mu, sigma) into the stage I policy.

    With an ``offset_filter`` (``armor-ekf``) the filter runs first on O_t and E_t; the student and the policy then
    read O_t with the filter's horizontal offset taken out of the position. X_hat's horizontal position offset is
    zero (the offset is already out), and while the filter holds its offset (its alarm, or the estimate's return to the
    GPS fix after the spoof) all of X_hat is (``NumpyStudent.step``'s
    ``filter_alarm``), so the policy flies the corrected flight as the attack-free one it was trained on. The GPS
    attack probability is the filter's alarm (:func:`gps_probability`), the other classes the student's head.

    It steps numpy copies of the networks (:mod:`armor_mav.inference`, several times faster than torch
    at batch size one); ``student`` and ``policy`` stay available as given (torch modules, or the numpy copies
    when loaded from an .npz file)."""

    def __init__(self, student: models.StudentLSTM | models.TrackingStudent | NumpyStudent,
                 policy: models.Policy | NumpyPolicy, name: str = "armor",
                 offset_filter: SpoofDetector | None = None) -> None:
        self.name = name
        self.student, self.policy = student, policy
        self._student = student if isinstance(student, NumpyStudent) else NumpyStudent(student)
        self._policy = policy if isinstance(policy, NumpyPolicy) else NumpyPolicy(policy)
        self.offset_filter = offset_filter
        self._held = False  # the filter held its offset on the last step
        if offset_filter is not None and not self._student.tracking:
            raise ValueError(f"{name}: an offset filter needs a TrackingStudent (its X_hat carries the offset)")
        # a student trained on E_t reads it, and so does the offset filter
        self.needs_evidence = self._student.evidence or offset_filter is not None
        self.last_action = np.zeros(oc.ACTION_DIM, np.float32)

    def set_rate(self, hz: float) -> None:
        """Run at ``hz`` control steps a second (the offset filter integrates over its step)."""
        if self.offset_filter is not None:
            self.offset_filter = SpoofDetector(dataclasses.replace(self.offset_filter.cfg, dt=1.0 / hz))

    def reset(self) -> None:
        self._student.reset()
        if self.offset_filter is not None:
            self.offset_filter.reset()
        self.last_action = np.zeros(oc.ACTION_DIM, np.float32)
        self._held = False

    def goal_moved(self, shift_ned: np.ndarray) -> None:
        if self._student.prev is not None:
            self._student.prev[oc.OBS_POS] += np.asarray(shift_ned, np.float32)
        if self.offset_filter is not None:
            self.offset_filter.goal_moved(shift_ned)

    def _act(self, obs, privileged):
        return self._act_evidence(obs, None)

    def _act_evidence(self, obs, evidence):
        feats = evidence_features(obs, evidence) if self._student.evidence else None
        off = self.offset_filter.step(obs, evidence) if self.offset_filter is not None else None
        if off is not None:  # the student flies the position the filter believes true, as in an attack-free flight
            held, self._held = self._held, self.offset_filter.holds_offset
            if held and not self._held:  # the spoof is over: what the student made of it is stale
                self._student.reset()
            obs = obs.copy()
            obs[0] -= off[0]
            obs[1] -= off[1]
        out = self._student.step(obs, self.last_action, feats,
                                 filter_alarm=None if off is None else self.offset_filter.holds_offset)
        a = self._policy(out["features"])
        self.last_action = np.clip(a, -1.0, 1.0).astype(np.float32)
        probs = dict(zip(oc.ATTACK_CLASSES, (1.0 / (1.0 + np.exp(-out["attack"].astype(np.float64)))).tolist()))
        info = {"mu": out["mu"], "sigma": out["sigma"], "recon": out["recon"], "attack_probs": probs}
        if off is not None:  # the GPS verdict is the filter's: its alarm is what moves the flown position
            probs["gps"] = gps_probability(self.offset_filter)
            info["offset"] = [float(off[0]), float(off[1]), 0.0]
        return a, info


class HrpController(Controller):
    """Hybrid recovery policy: an RL task policy, and the autopilot's PID hold (action 0 = hold at the
    current estimate) whenever a learned safety critic's risk exceeds ``threshold``; it hands back to the
    task policy only after ``hold_steps`` consecutive steps with risk below ``release``."""

    name = "hrp"

    def __init__(self, policy: models.Policy | NumpyPolicy, critic: models.SafetyCritic | inference.NumpySafetyCritic,
                 threshold: float = 0.5, release: float = 0.25, hold_steps: int = 15,
                 body: models.ObsBody | inference.NumpyObsBody | None = None) -> None:
        self.policy, self.critic, self.body = policy, critic, body
        self.threshold, self.release, self.hold_steps = threshold, release, hold_steps
        self.ops = _ops(policy)
        self.uses_torch = self.ops is _TorchOps
        self.reset()

    def reset(self) -> None:
        self.recovering = False
        self.calm = 0

    def _act(self, obs, privileged):
        ops = self.ops
        x = ops.scale(obs)
        a_task = obs_policy_action(self.policy, self.body, x)
        risk = float(ops.sigmoid(self.critic(x, ops.clip(a_task))))
        if not self.recovering and risk > self.threshold:
            self.recovering, self.calm = True, 0
        elif self.recovering:
            self.calm = self.calm + 1 if risk < self.release else 0
            if self.calm >= self.hold_steps:
                self.recovering = False
        a = np.zeros(oc.ACTION_DIM) if self.recovering else ops.numpy(a_task)
        return a, {"risk": risk, "recovering": self.recovering}


SELF_CHECK_STEPS = 10


def reference_observations(steps: int = SELF_CHECK_STEPS) -> list[np.ndarray]:
    """A fixed O_t sequence: a level vehicle closing on a goal 10 m north-east and 5 m up, slowing as it goes."""
    out = []
    for k in range(steps):
        f = 1.0 - k / (2 * steps)
        out.append(oc.build_observation((-10.0 * f, -10.0 * f, 5.0 * f), (2.0 * f, 2.0 * f, -0.5 * f),
                                        (0.01, -0.02, 0.3), (0.0, 0.0, 0.01), (0.0, 0.0, 0.0)))
    return out


def _finite(value: object) -> bool:
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, (np.ndarray, np.generic, float, int, list, tuple)):
        arr = np.asarray(value)
        return not np.issubdtype(arr.dtype, np.number) or bool(np.all(np.isfinite(arr)))
    return True


def self_check(ctrl: Controller, source: str) -> None:
    """Run ``ctrl`` over :func:`reference_observations` and reset it; ValueError (one line naming ``source``) if
    an action or a number it reports is not finite (NaN or infinite weights, an overflowing network)."""
    privileged = np.zeros(oc.PRIV_DIM, np.float32) if ctrl.needs_privileged else None
    ctrl.reset()
    try:
        for k, obs in enumerate(reference_observations()):
            action, info = ctrl.act(obs, privileged)
            if not _finite(action) or not _finite(info):
                raise ValueError(f"{source}: {ctrl.name} gives non-finite outputs on the reference input (step {k}): "
                                 "refusing weights that would only ever hold")
    finally:
        ctrl.reset()


def weight_path(name: str, weights_dir: str | Path | None = None, fmt: str = "pt") -> Path:
    """The weight file of learned controller ``name`` (KeyError for pid and pid-ekf); ``fmt`` "pt" or "npz"."""
    return Path(weights_dir or weight_files.WEIGHTS_DIR) / f"{_WEIGHT_FILE[name]}.{fmt}"


def load_controller(name: str, weights_dir: str | Path | None = None, fmt: str | None = None) -> Controller:
    """A fresh controller by registry name (weights from the package unless ``weights_dir`` is given).

    ``fmt``: "pt" (torch modules, as training and evaluation use), "npz" (numpy copies, no torch), or None:
    "pt" where torch is installed, else "npz"."""
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(NAMES)}")
    if name == "pid":
        return PidController()
    if name == "pid-ekf":
        return PidEkfController()
    fmt = fmt or ("pt" if torch_available() else "npz")
    if fmt not in FORMATS:
        raise ValueError(f"unknown weight format {fmt!r}; expected one of {', '.join(FORMATS)}")
    path = weight_path(name, weights_dir, fmt)
    if fmt == "npz":
        nets, record = weight_files.load_arrays(path)
        try:
            mods = {k: inference.numpy_module(n) for k, n in nets.items()}
        except ValueError as e:
            raise ValueError(f"weight file {path.name}: {e}") from None
        ctrl = _from_weights(name, mods, record)
    else:
        ctrl = _from_weights(name, *weight_files.load_weights(path))
    self_check(ctrl, f"weight file {path}")
    return ctrl


def _from_weights(name: str, mods: dict, record: dict) -> Controller:
    need = {"armor": ("student", "policy"), "armor-ekf": ("student", "policy"), "armor-v1": ("student", "policy"),
            "armor-teacher": ("teacher", "policy"), "baseline-rl": ("policy",), "rarl": ("policy",),
            "hrp": ("policy", "critic"), "armor-zs-gps": ("student", "policy"),
            "armor-zs-gyro": ("student", "policy")}[name]
    missing = [k for k in need if k not in mods]
    if missing:
        raise ValueError(f"weights for {name} lack module(s) {', '.join(missing)}")
    if name == "armor-teacher":
        return TeacherController(mods["teacher"], mods["policy"])
    if name == "armor-ekf":
        return ArmorController(mods["student"], mods["policy"], name, offset_filter=SpoofDetector())
    if name in ("armor", "armor-v1", "armor-zs-gps", "armor-zs-gyro"):
        return ArmorController(mods["student"], mods["policy"], name)
    if name == "hrp":
        sw = record.get("switch", {})
        return HrpController(mods["policy"], mods["critic"], float(sw.get("threshold", 0.5)),
                             float(sw.get("release", 0.25)), int(sw.get("hold_steps", 15)), mods.get("body"))
    return ObsPolicyController(mods["policy"], name, mods.get("body"))
