"""Online attack alerts from the encoder's attack-type head and latent sigma.

An alert fires when one attack class stays above ``threshold`` for ``confirm_s`` (so one
noisy tick does not page the pilot); it is repeated at most every ``repeat_s`` while the
attack lasts and cleared once the probability has stayed below ``clear`` for ``confirm_s``.
Sigma (mean of the latent's standard deviations) is compared with its median over the first
``sigma_baseline_s`` of control: each alert carries that ratio, and a ratio above
``sigma_ratio`` is an alert of its own ("state uncertainty high"), whatever the attack head says.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from armor_mav.observation import ALERT_NAMES, ATTACK_CLASSES

UNCERTAINTY = "uncertainty"  # the alert kind raised from sigma alone


@dataclass(frozen=True)
class AlertConfig:
    threshold: float = 0.6
    clear: float = 0.4
    confirm_s: float = 1.0
    repeat_s: float = 10.0
    sigma_baseline_s: float = 3.0
    sigma_ratio: float = 2.0  # mean sigma this many times its start-of-flight median: uncertainty alert
    sigma_clear: float = 1.5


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
        """Feed one tick (time in s, probabilities over ATTACK_CLASSES, latent sigma); returns new alerts."""
        if self._t0 is None:
            self._t0 = t
        ratio = self._sigma_ratio(t, sigma)
        out: list[Alert] = []
        probs = None if attack_probs is None else np.asarray(attack_probs, dtype=float)
        if probs is not None and probs.shape == (len(ATTACK_CLASSES),) and np.all(np.isfinite(probs)):
            for i, kind in enumerate(ATTACK_CLASSES[1:], start=1):
                out += self._track(t, kind, float(probs[i]), self.cfg.threshold, self.cfg.clear, ratio)
        if ratio is not None:
            out += self._track(t, UNCERTAINTY, ratio, self.cfg.sigma_ratio, self.cfg.sigma_clear, ratio)
        return out

    def _track(self, t: float, kind: str, value: float, high: float, low: float, ratio: float | None) -> list[Alert]:
        """Debounced high/low state of one signal: an alert on confirmed rise (repeated), one on confirmed fall."""
        if value >= high:
            self._below_since.pop(kind, None)
            since = self._above_since.setdefault(kind, t)
            last = self._active.get(kind)
            if t - since >= self.cfg.confirm_s and (last is None or t - last >= self.cfg.repeat_s):
                self._active[kind] = t
                return [self._make(t, kind, "suspected", value, ratio)]
            return []
        self._above_since.pop(kind, None)
        if kind in self._active and value < low:
            since = self._below_since.setdefault(kind, t)
            if t - since >= self.cfg.confirm_s:
                del self._active[kind]
                self._below_since.pop(kind, None)
                return [self._make(t, kind, "cleared", value, ratio)]
        return []

    def _make(self, t: float, kind: str, event: str, p: float, ratio: float | None) -> Alert:
        name = ALERT_NAMES.get(kind, kind)
        if kind == UNCERTAINTY:
            text = f"ARMOR: state uncertainty high (sigma x{p:.1f})" if event == "suspected" else \
                "ARMOR: state uncertainty back to normal"
        elif event == "suspected":
            text = f"ARMOR: {name} suspected (p={p:.2f})"
        else:
            text = f"ARMOR: {name} cleared"
        return Alert(t - (self._t0 or 0.0), kind, event, p, ratio, text[:50])
