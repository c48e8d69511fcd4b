"""The ArduPilot dialect's parameter table, and what its ``SIM_*`` parameters do to the shared attack path.

ArduPilot sends every parameter's value as a float (no byte-wise INT32 image). The table holds the
ArduCopter parameters the front acts on, the ``SIM_*`` parameters the attack tools set, and the
``ATK_*`` attack parameters both dialects share (``params.py``).

``SIM_*`` mapping onto the attack families (``simulator/attacks.py``), through the same schedule the
scenario files, INJECT_FAILURE and ATK_* use:

- ``SIM_GPS1_GLTCH_X`` / ``_Y`` (degrees of latitude / longitude) and ``_Z`` (metres up) are one
  offset of the GPS fix, held until changed: a ``gps-stair`` attack with the offset as magnitude,
  reached in steps of at most ``STAIR_STEP`` every ``STAIR_PERIOD`` (at once below 20 m), in the
  "extended" range (up to 100 m; more is refused). Under 1 m (the table's smallest GPS magnitude)
  the value is stored but nothing is applied. An attack lasts at most 60 s, so a held offset is
  renewed as it ends (:meth:`SimParams.renew`).
- ``SIM_GPS1_ENABLE = 0`` switches the receiver off (``SitlState.gps_enabled``): no fix, and the EKF
  failsafe (``ardupilot_events.py``). Our estimator is not told: it keeps its last GPS-aided state.
- The gyro, accelerometer, compass and flow ``SIM_*`` parameters are stored and listed, but have no
  effect: they are noise, constant biases and sensor loss, none of which is one of our attack families
  (oscillatory gyro and accelerometer, random compass and flow biases). Setting one says so once.
"""

from __future__ import annotations

import math

from simulator.attacks import AttackSpec, ScenarioError
from simulator.sitl.params import INT32, PARAMS, REAL32, ParamSpec, _p
from simulator.sitl.state import SitlState

STAIR_STEP, STAIR_PERIOD = 20.0, 0.5  # the stair family's largest step (m), shortest period (s)
GLITCH_MIN, GLITCH_MAX = 1.0, 100.0  # m: the extended GPS magnitude range
GLITCH_DURATION = 60.0  # s: the longest GPS attack; a held offset is renewed after it
GLITCH = ("SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y", "SIM_GPS1_GLTCH_Z")
_M_PER_DEG_LAT = 6371000.0 * math.pi / 180.0

# Defaults: ArduCopter's, but the speeds and RTL_ALT, which are the PX4 dialect's so both fly alike.
ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    _p("SYSID_THISMAV", INT32, 1, 1, 1, "MAVLink system id", readonly=True),
    _p("FRAME_CLASS", INT32, 1, 1, 1, "1 = quad", readonly=True),
    _p("FRAME_TYPE", INT32, 1, 1, 1, "1 = X", readonly=True),
    _p("DISARM_DELAY", INT32, 10, 0, 127, "disarm if armed on the ground without takeoff (s, 0 off)"),
    _p("RTL_ALT", INT32, 1000, 200, 30000, "return altitude above home (cm)"),
    _p("LAND_SPEED", INT32, 70, 30, 200, "final descent speed (cm/s)"),
    _p("WPNAV_SPEED", REAL32, 500, 20, 2000, "horizontal speed limit (cm/s)"),
    _p("WPNAV_SPEED_UP", REAL32, 150, 10, 1000, "climb speed, also of the takeoff (cm/s)"),
    _p("SIM_GPS1_ENABLE", INT32, 1, 0, 1, "GPS 1 on (0: no fix, EKF failsafe)"),
    _p("SIM_GPS1_GLTCH_X", REAL32, 0, -0.01, 0.01, "GPS 1 latitude offset (deg)"),
    _p("SIM_GPS1_GLTCH_Y", REAL32, 0, -0.01, 0.01, "GPS 1 longitude offset (deg)"),
    _p("SIM_GPS1_GLTCH_Z", REAL32, 0, -1000, 1000, "GPS 1 altitude offset (m)"),
    _p("SIM_GYR1_RND", REAL32, 0, 0, 100, "gyro 1 noise (stored, not emulated)"),
    _p("SIM_ACC1_RND", REAL32, 0, 0, 100, "accelerometer 1 noise (stored, not emulated)"),
    _p("SIM_ACC1_BIAS_X", REAL32, 0, -100, 100, "accelerometer 1 bias x (stored, not emulated)"),
    _p("SIM_ACC1_BIAS_Y", REAL32, 0, -100, 100, "accelerometer 1 bias y (stored, not emulated)"),
    _p("SIM_ACC1_BIAS_Z", REAL32, 0, -100, 100, "accelerometer 1 bias z (stored, not emulated)"),
    _p("SIM_MAG1_OFS_X", REAL32, 0, -5000, 5000, "compass 1 offset x (stored, not emulated)"),
    _p("SIM_MAG1_OFS_Y", REAL32, 0, -5000, 5000, "compass 1 offset y (stored, not emulated)"),
    _p("SIM_MAG1_OFS_Z", REAL32, 0, -5000, 5000, "compass 1 offset z (stored, not emulated)"),
    _p("SIM_FLOW_ENABLE", INT32, 0, 0, 1, "optical flow sensor (stored, not emulated)"),
) + tuple(p for p in PARAMS if p.name.startswith("ATK_"))
NOT_EMULATED = frozenset(p.name for p in ARDUPILOT_PARAMS if "not emulated" in p.doc)


class SimParams:
    """The SIM_* parameters' effects on one run (``SitlState.on_param``); ``glitch`` is the attack they hold."""

    def __init__(self, state: SitlState) -> None:
        self.state = state
        self.glitch: AttackSpec | None = None
        self.said: set[str] = set()  # not-emulated parameters already announced
        self.notes: list[str] = []  # what to announce (the events hook sends them)

    def offset(self) -> tuple[float, float, float]:
        """The GPS offset the SIM_GPS1_GLTCH_* parameters describe, NED metres."""
        v = self.state.params.values
        lat = math.radians(self.state.origin.lat)
        return (v[GLITCH[0]] * _M_PER_DEG_LAT, v[GLITCH[1]] * _M_PER_DEG_LAT * math.cos(lat), -v[GLITCH[2]])

    def __call__(self, name: str, value: float) -> str | None:
        if name in GLITCH:
            return self._set_glitch()
        if name == "SIM_GPS1_ENABLE":
            self.state.gps_enabled = value == 1
        elif name in NOT_EMULATED and name not in self.said:
            self.said.add(name)
            self.notes.append(f"sitl: {name} is stored but not emulated")
        return None

    def _spec(self, start: float) -> AttackSpec | None:
        n, e, d = self.offset()
        size = math.sqrt(n * n + e * e + d * d)
        if size < GLITCH_MIN:
            return None
        if size > GLITCH_MAX:
            raise ScenarioError(f"GPS offset {size:.0f} m beyond {GLITCH_MAX:g} m")
        return AttackSpec(sensor="gps", pattern="stair", magnitude=size, start=start, duration=GLITCH_DURATION,
                          direction=(n / size, e / size, d / size), step=min(size, STAIR_STEP), period=STAIR_PERIOD,
                          ranges="extended")

    def _set_glitch(self) -> str | None:
        try:
            spec = self._spec(self.state.attacks.now())
        except ScenarioError as e:
            return f"SIM_GPS1_GLTCH refused: {e}"
        self._replace(spec)
        return None

    def _replace(self, spec: AttackSpec | None) -> None:
        """The held offset is now ``spec`` (None: none). Only the present is ever evaluated, so the old one goes."""
        attacks, sched = self.state.attacks, self.state.sim.schedule
        if self.glitch is not None:
            sched.specs = [s for s in sched.specs if s is not self.glitch]
            attacks.quiet.discard(id(self.glitch))
        self.glitch = spec
        if spec is not None:
            sched.add(spec)
            attacks.quiet.add(id(spec))

    def renew(self) -> None:
        """A held offset outlives one attack: start the next as the last one ends."""
        g = self.glitch
        if g is not None and self.state.attacks.now() >= g.end - self.state.sim.dt:
            self._replace(self._spec(g.end))
