"""The simulation: one step API over physics, sensors, attacks, estimator and autopilot.

    sim = Simulation(airframe="x500", seed=1)
    sim.reset(airborne_alt=5.0)
    sim.autopilot.set_target(PositionTarget(pos=np.array([10.0, 0, -5])))
    sim.step(8)            # eight physics steps = 1/30 s

``injection`` chooses where attacks act (docs/design.md, "Where attacks act"):
``"estimator"`` - the attacked sensors feed the one estimator that both the autopilot
and the telemetry use; ``"observation"`` - the autopilot flies on an estimator fed with
clean sensors and only the telemetry estimate (``sim.estimate``) is spoofed.

A step whose outcome is not finite (truth or estimate) raises :class:`NonFiniteStateError`
instead of carrying NaN on; the run must then be reset.
"""

from __future__ import annotations

import math

import numpy as np

from simulator.airframe import Airframe, load_airframe
from simulator.attacks import AttackSchedule, AttackState, RawAttack, apply_attack
from simulator.autopilot import Autopilot, AutopilotParams, Mode
from simulator.estimator import EstimatedState, Estimator, EstimatorConfig
from simulator.physics import QuadPhysics, TrueState
from simulator.sensors import SensorConfig, SensorReadings, SensorSuite

INJECTIONS = ("estimator", "observation")


class NonFiniteStateError(ValueError):
    """The simulated state stopped being finite (or its arithmetic failed): the run cannot go on."""


class Simulation:
    def __init__(self, airframe: str | Airframe = "x500", seed: int = 0, physics_hz: float = 240.0,
                 injection: str = "estimator", gui: bool = False,
                 sensor_config: SensorConfig | None = None,
                 estimator_config: EstimatorConfig | None = None,
                 autopilot_params: AutopilotParams | None = None) -> None:
        if injection not in INJECTIONS:
            raise ValueError(f"injection must be one of {INJECTIONS}, got {injection!r}")
        self.airframe = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
        self.dt = 1.0 / physics_hz
        self.injection = injection
        self.physics = QuadPhysics(self.airframe, self.dt, gui=gui)
        self.sensors = SensorSuite(physics_hz, seed, sensor_config)
        gps_hz = self.sensors.cfg.gps_hz
        self.estimator = Estimator(self.dt, estimator_config, gps_hz)
        self._clean_estimator = Estimator(self.dt, estimator_config, gps_hz) if injection == "observation" else None
        self.autopilot = Autopilot(self.airframe, physics_hz, params=autopilot_params)
        self.schedule = AttackSchedule()
        self.attack_state = AttackState()
        self.readings = self.sensors.readings
        self.seed = seed
        self.time = 0.0
        self.steps = 0
        self.reset(seed)

    # ------------------------------------------------------------------
    def reset(self, seed: int | None = None, start_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
              yaw: float = 0.0, airborne_alt: float | None = None,
              schedule: AttackSchedule | None = None) -> None:
        """Start a new run; with ``airborne_alt`` the vehicle starts hovering, armed, in HOLD."""
        if seed is not None:
            self.seed = seed
        self.sensors.reset(self.seed)
        self.schedule = schedule if schedule is not None else AttackSchedule()
        pos = np.array(start_ned, dtype=float)
        airborne = airborne_alt is not None
        if airborne:
            pos[2] = -float(airborne_alt)
        self.physics.reset(pos, yaw, self.airframe.hover_rotor_speed if airborne else 0.0)
        truth = self.physics.state
        for est in (self.estimator, self._clean_estimator):
            if est is not None:
                est.reset(truth.pos, yaw)
        home = truth.pos.copy()
        home[2] = 0.0 if airborne else truth.pos[2]
        self.autopilot.reset(armed=airborne, mode=Mode.HOLD, hold_pos=truth.pos, yaw=yaw, landed=not airborne)
        self.autopilot.home = home
        self.time = 0.0
        self.steps = 0
        self.attack_state = AttackState()
        self.readings = self.sensors.readings
        self._est_for_control = self.estimator.state
        self._control_est = self.estimator if self._clean_estimator is None else self._clean_estimator

    def close(self) -> None:
        self.physics.close()

    # ------------------------------------------------------------------
    @property
    def truth(self) -> TrueState:
        return self.physics.state

    @property
    def estimate(self) -> EstimatedState:
        """The estimate the vehicle reports (MAVLink telemetry, O_t)."""
        return self.estimator.state

    @property
    def control_estimate(self) -> EstimatedState:
        """The estimate the autopilot's loops fly on."""
        return self._est_for_control

    @property
    def readings(self) -> SensorReadings:
        """The (possibly attacked) readings the estimator received at the last step."""
        if self._readings is None:
            raw = self._raw_readings
            self._readings = self.sensors.readings if raw is self.sensors.raw else raw.write_to(SensorReadings())
        return self._readings

    @readings.setter
    def readings(self, r: SensorReadings) -> None:
        self._readings = r
        self._raw_readings = None

    @property
    def attack_state(self) -> AttackState:
        """Biases applied at the last step and the privileged summary."""
        if self._attack_state is None:
            raw = self._raw_attack
            self._attack_state = AttackState() if raw is None else raw.to_state()
        return self._attack_state

    @attack_state.setter
    def attack_state(self, st: AttackState) -> None:
        self._attack_state = st
        self._raw_attack = None

    def attack_time(self) -> float | None:
        """Time on the schedule's clock (None while it has not started)."""
        if self.schedule.reference == "arming":
            t0 = self.autopilot.arm_time
            return None if t0 is None else self.autopilot.time - t0
        return self.time

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps.

        GPS, magnetometer and flow biases matter to the estimator only on steps with a new
        sample of that sensor (it reads those fields nowhere else), so unless a gyroscope
        or accelerometer attack is scheduled the schedule is evaluated only on such steps
        and on the last one, whose readings and attack state are the ones kept.
        """
        phys, sensors, schedule = self.physics, self.sensors, self.schedule
        ap, est, clean_est, ctrl = self.autopilot, self.estimator, self._clean_estimator, self._control_est
        dt, t = self.dt, self.time
        on_arming = schedule.reference == "arming"
        targets = schedule.sensors()
        every_step = "gyro" in targets or "accel" in targets
        on_gps, on_mag, on_flow = "gps" in targets, "mag" in targets, "flow" in targets
        raw_attack: RawAttack | None = None
        attacked = sensors.raw
        last = n - 1
        try:
            for i in range(n):
                clean = sensors.sample(phys.pos, phys.vel, phys.acc, phys.rot, phys.rates, phys.on_ground)
                attacked, raw_attack = clean, None
                if schedule.specs and (every_step or i == last or (on_gps and clean.new_gps)
                                       or (on_mag and clean.new_mag) or (on_flow and clean.new_flow)):
                    if on_arming:  # the schedule's clock, as attack_time()
                        ta = None if ap.arm_time is None else ap.time - ap.arm_time
                    else:
                        ta = t
                    if ta is not None:
                        raw_attack = schedule.evaluate(ta)
                        attacked = apply_attack(clean, raw_attack)
                est.update(attacked)
                if clean_est is not None:
                    clean_est.update(clean)
                phys.step(ap.update(ctrl))
                t += dt
        except ArithmeticError as e:  # e.g. a division by zero in a loop fed an absurd value
            raise NonFiniteStateError(f"simulation step failed at t={t:.3f} s: {type(e).__name__}: {e}") from e
        px, py, pz = phys.pos
        vx, vy, vz = phys.vel
        wx, wy, wz = phys.rates
        ex, ey, ez = est.out_pos
        cx, cy, cz = ctrl.out_pos
        s = px + py + pz + vx + vy + vz + wx + wy + wz + ex + ey + ez + cx + cy + cz
        if s - s != 0.0:  # one test for NaN or inf anywhere in the sum
            raise NonFiniteStateError(f"simulated state is not finite at t={t:.3f} s (truth position "
                                      f"{_fmt(phys.pos)}, velocity {_fmt(phys.vel)}, estimate {_fmt(est.out_pos)})")
        self.time = t
        self.steps += n
        if n > 0:
            self._raw_attack, self._attack_state = raw_attack, None
            self._raw_readings, self._readings = attacked, None
            est.publish()
            if clean_est is not None:
                clean_est.publish()
            self._est_for_control = ctrl.state


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:.3g}" if math.isfinite(x) else str(x) for x in v) + ")"
