"""Online attack alerts from the encoder's attack-type head and latent sigma.

An alert fires when one attack class stays above ``threshold`` for ``confirm_s`` (so one
noisy tick does not page the pilot); it is repeated at most every ``repeat_s`` while the
attack lasts and cleared once the probability has stayed below ``clear`` for ``confirm_s``.
Sigma (mean of the latent's standard deviations) is reported with each alert relative to
its median over the first seconds of the flight.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from armor_mav.observation import ATTACK_CLASSES

ALERT_NAMES = {
    "gps": "GPS spoofing",
    "gyro": "gyro attack",
    "accel": "accelerometer attack",
    "mag": "magnetometer spoofing",
    "flow": "optical-flow spoofing",
}


@dataclass(frozen=True)
class AlertConfig:
    threshold: float = 0.6
    clear: float = 0.4
    confirm_s: float = 1.0
    repeat_s: float = 10.0
    sigma_baseline_s: float = 3.0


@dataclass
class Alert:
    t: float  # seconds since the detector started
    kind: str  # attack class, e.g. "gps"
    event: str  # "suspected" or "cleared"
    p: float
    sigma_ratio: float | None
    text: str  # STATUSTEXT (<= 50 characters)


@dataclass
class AttackDetector:
    cfg: AlertConfig = field(default_factory=AlertConfig)
    _above_since: dict[str, float] = field(default_factory=dict)
    _below_since: dict[str, float] = field(default_factory=dict)
    _active: dict[str, float] = field(default_factory=dict)  # class -> last announcement time
    _sigma_hist: list[float] = field(default_factory=list)
    _sigma_base: float | None = None
    _t0: float | None = None

    @property
    def active(self) -> set[str]:
        return set(self._active)

    def _sigma_ratio(self, t: float, sigma) -> float | None:
        if sigma is None:
            return None
        s = float(np.mean(np.asarray(sigma, dtype=float)))
        if not np.isfinite(s):
            return None
        if self._sigma_base is None:
            if t - self._t0 < self.cfg.sigma_baseline_s:
                self._sigma_hist.append(s)
                return None
            self._sigma_base = float(np.median(self._sigma_hist)) if self._sigma_hist else s
        return s / self._sigma_base if self._sigma_base > 0 else None

    def update(self, t: float, attack_probs, sigma=None) -> list[Alert]:
        """Feed one tick (time in s, probabilities over ATTACK_CLASSES); returns new alerts."""
        if self._t0 is None:
            self._t0 = t
        ratio = self._sigma_ratio(t, sigma)
        if attack_probs is None:
            return []
        probs = np.asarray(attack_probs, dtype=float)
        if probs.shape != (len(ATTACK_CLASSES),) or not np.all(np.isfinite(probs)):
            return []
        out: list[Alert] = []
        for i, kind in enumerate(ATTACK_CLASSES[1:], start=1):
            p = float(probs[i])
            if p >= self.cfg.threshold:
                self._below_since.pop(kind, None)
                since = self._above_since.setdefault(kind, t)
                last = self._active.get(kind)
                due = last is None or t - last >= self.cfg.repeat_s
                if t - since >= self.cfg.confirm_s and due:
                    self._active[kind] = t
                    out.append(self._make(t, kind, "suspected", p, ratio))
            else:
                self._above_since.pop(kind, None)
                if kind in self._active and p < self.cfg.clear:
                    since = self._below_since.setdefault(kind, t)
                    if t - since >= self.cfg.confirm_s:
                        del self._active[kind]
                        self._below_since.pop(kind, None)
                        out.append(self._make(t, kind, "cleared", p, ratio))
        return out

    def _make(self, t: float, kind: str, event: str, p: float, ratio: float | None) -> Alert:
        name = ALERT_NAMES.get(kind, kind)
        if event == "suspected":
            text = f"ARMOR: {name} suspected (p={p:.2f})"
        else:
            text = f"ARMOR: {name} cleared"
        return Alert(t - (self._t0 or 0.0), kind, event, p, ratio, text[:50])
