"""The geofence checked against the sensor evidence E_t, not only against the (forgeable, spoofable) estimate.

The safety layer checks each setpoint against the fence in the estimate's frame. When that frame is
wrong (a GPS spoofer moves the autopilot's estimator, or a forged LOCAL_POSITION_NED stream is
believed), the setpoints stay inside the fence while the vehicle leaves it. :class:`EvidenceFence`
says where the sensors put the vehicle:

* **flow**: the flow-velocity residual detector of :mod:`armor_mav.classical` dead-reckons the flow
  from the last instant nothing was suspected; once it fires, the vehicle is at the estimate minus the
  offset it found;
* **GPS**: the raw GPS fix (E_t's gps block), which a forged LOCAL_POSITION_NED does not move;
* **baro**: the barometer's altitude (E_t's baro block), for the fence's ceiling (not its floor: a
  barometer's offset near the ground is of the order of the margin).

Any of them outside the fence by more than ``margin_m`` while the estimate is inside is a breach
the estimate does not show, and the safety layer holds. A vehicle the estimate already places
outside is left to the setpoint check, so the way back into the fence is never blocked. What stays
possible: a spoof that moves GPS and flow together, or one slow enough that the dead-reckoning anchor
follows it (the detector's ``anchor_s``), is not seen; without a valid flow or GPS block only the
estimate is checked.
"""

from __future__ import annotations

import math

import numpy as np

from armor_mav import observation as oc
from armor_mav.classical import SpoofDetector, SpoofDetectorConfig
from armor_mav.daemon.safety import SafetyConfig

_GPS_N, _GPS_E, _BARO_D = oc.evidence_index("gps_n"), oc.evidence_index("gps_e"), oc.evidence_index("baro_d")
_GPS_OK, _BARO_OK = oc.EVIDENCE_VALID["gps"], oc.EVIDENCE_VALID["baro"]


class EvidenceFence:
    """Per control tick: the estimate, O_t and E_t in; :attr:`reason` is a breach only the evidence shows."""

    def __init__(self, cfg: SafetyConfig, rate_hz: float = oc.CONTROL_HZ, margin_m: float = 2.0) -> None:
        self.cfg, self.margin_m = cfg, margin_m
        self.detector = SpoofDetector(SpoofDetectorConfig(dt=1.0 / rate_hz))
        self.reason = ""  # empty while the evidence agrees with the fence
        self.positions: dict[str, tuple[float, ...]] = {}  # where each source puts the vehicle (NED, m)

    def reset(self) -> None:
        self.detector.reset()
        self.reason, self.positions = "", {}

    def _estimate_outside(self, pos: np.ndarray) -> bool:
        c = self.cfg
        return math.hypot(pos[0], pos[1]) > c.fence_radius or not c.fence_min_alt <= -pos[2] <= c.fence_max_alt

    def update(self, pos: np.ndarray, obs: np.ndarray, evidence: np.ndarray | None) -> str:
        """Take in one tick's estimated position (local NED), O_t and E_t; returns :attr:`reason`."""
        self.reason, self.positions = "", {}
        if evidence is None or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(obs))):
            return ""
        o = np.array(obs, dtype=float)
        o[oc.OBS_POS] = pos  # the detector in the absolute frame: no goal moves to follow
        offset = self.detector.step(o, evidence)
        if self.detector.alarm:
            n, e = (pos[:2] - offset).tolist()
            self.positions["flow"] = (n, e)
        if evidence[_GPS_OK] > 0.5:
            self.positions["GPS"] = (float(evidence[_GPS_N]), float(evidence[_GPS_E]))
        if evidence[_BARO_OK] > 0.5:
            self.positions["baro"] = (float(evidence[_BARO_D]),)
        if self._estimate_outside(pos):
            return ""  # the estimate itself is outside: the setpoint check brings it back
        limit = self.cfg.fence_radius + self.margin_m
        for name, p in self.positions.items():
            if len(p) == 2 and math.hypot(*p) > limit:
                self.reason = f"{name} outside geofence"
            elif len(p) == 1 and -p[0] > self.cfg.fence_max_alt + self.margin_m:
                self.reason = f"{name} above geofence"
            if self.reason:
                break
        return self.reason
