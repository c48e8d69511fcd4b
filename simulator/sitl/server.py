"""The SITL run loop: one process, one thread, physics in short chunks between socket polls.

Time: simulated time advances in whole physics steps. With ``speed`` it tracks ``speed`` times
the wall clock (as fast as it can when it cannot keep up); with ``lockstep`` it advances only as
the controller sends setpoints (see :meth:`SitlServer._allowed_steps` and the README). Every
message timestamp (``time_boot_ms``, ``time_usec``) is simulated time.

I/O never waits for physics to finish more than one chunk: the loop polls every socket between
chunks of at most ``max_chunk_steps`` physics steps (1/30 s simulated, about 1 ms of CPU), and
while the simulation has nothing to do it blocks in ``select`` on the sockets, so commands and
parameter requests are answered at once. Heartbeats go out at 1 Hz of simulated time and at
least once a wall-clock second, so a stalled lockstep never looks like a lost link.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import common as mavlink

from simulator.attacks import AttackSchedule, load_scenario
from simulator.autopilot import Mode
from simulator.sitl.attack_control import AttackAnnouncer, describe
from simulator.sitl.geo import GeoOrigin
from simulator.sitl.handlers import Handlers
from simulator.sitl.link import LinkSpec, UdpLink, pack_template
from simulator.sitl.params import ParamTable
from simulator.sitl.telemetry import DEFAULT_RATES, TRUTH_MESSAGES, Telemetry
from simulator.world import Simulation

M = mavlink
DEFAULT_HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL's default (Zurich)


FORWARDED = frozenset({"STATUSTEXT"})  # message types passed on between links (PX4 forwards all with -f)


def default_links(truth_on_companion: bool = False) -> tuple[LinkSpec, ...]:
    return (LinkSpec(14580, 14540, "onboard", truth_on_companion, "api"),
            LinkSpec(18570, 14550, "normal", True, "gcs"))


@dataclass
class SitlConfig:
    airframe: str = "x500"
    speed: float = 1.0
    lockstep: bool = False
    lockstep_period: float = 1.0 / 30.0  # s of simulated time granted per setpoint
    lockstep_timeout: float = 0.5  # wall s without a setpoint before free-running at real time; 0 = never
    scenario: str | None = None
    home: GeoOrigin = DEFAULT_HOME
    seed: int = 0
    injection: str = "estimator"
    links: tuple[LinkSpec, ...] = field(default_factory=default_links)
    duration: float | None = None  # stop after this much simulated time
    max_chunk_steps: int = 8
    log: Callable[[str], None] | None = None


class _Stream:
    __slots__ = ("interval", "due")

    def __init__(self, interval: float, due: float) -> None:
        self.interval = interval
        self.due = due


class SitlServer:
    def __init__(self, cfg: SitlConfig) -> None:
        if cfg.speed <= 0 or cfg.speed != cfg.speed:
            raise ValueError(f"--speed must be a positive number, got {cfg.speed}")
        if cfg.lockstep and not 0.001 <= cfg.lockstep_period <= 1.0:
            raise ValueError(f"--lockstep-period must be in [0.001, 1] s, got {cfg.lockstep_period}")
        if cfg.lockstep_timeout < 0:
            raise ValueError(f"--lockstep-timeout must be >= 0, got {cfg.lockstep_timeout}")
        if not cfg.links:
            raise ValueError("at least one link is needed")
        ports = [s.bind_port for s in cfg.links]
        if len(set(ports)) != len(ports):
            raise ValueError(f"links bind the same port twice: {ports}")
        self.cfg = cfg
        self.origin = cfg.home
        schedule = load_scenario(cfg.scenario) if cfg.scenario else AttackSchedule()
        self.sim = Simulation(cfg.airframe, seed=cfg.seed, injection=cfg.injection)
        self.sim.reset(cfg.seed, schedule=schedule)
        self.params = ParamTable()
        self.telemetry = Telemetry(self)
        self.links: list[UdpLink] = []
        try:
            for spec in cfg.links:
                self.links.append(UdpLink(spec))
        except OSError:
            self.close()
            raise
        self.streams: list[dict[str, _Stream]] = [self._default_streams(link) for link in self.links]
        self.handlers = Handlers(self)
        self.announcer = AttackAnnouncer()
        self.param_attack = None  # the spec ATK_ENABLE started
        self.attack_seed = cfg.seed * 1000 + 1
        self._stop = False
        self._last_hb_wall = [0.0] * len(self.links)
        self._last_state: tuple = ()
        self._armed_ground_since: float | None = None
        self._armed_time = 0.0
        # lockstep bookkeeping (in physics steps / wall seconds)
        self.period_steps = max(1, round(cfg.lockstep_period / self.sim.dt))
        self.granted_steps = 0
        self._last_setpoint_wall: float | None = None
        self._free_anchor: tuple[float, int] | None = None
        self._anchor: tuple[float, int] = (0.0, 0)
        self.stats = {"chunks": 0, "wall": 0.0}
        self._text_id = 0
        self._next_due_time = 0.0
        self._start_wall = time.monotonic()
        self._last_chunk = 0

    # ------------------------------------------------------------------ streams
    def _default_streams(self, link: UdpLink) -> dict[str, _Stream]:
        rates = DEFAULT_RATES[link.spec.profile]
        out = {"HEARTBEAT": _Stream(1.0, 0.0)}
        for name, hz in rates.items():
            if name in TRUTH_MESSAGES and not link.spec.truth:
                continue
            out[name] = _Stream(1.0 / hz, 0.0)
        return out

    def default_interval(self, link_index: int, name: str) -> float | None:
        link = self.links[link_index]
        if name in TRUTH_MESSAGES and not link.spec.truth:
            return None
        hz = DEFAULT_RATES[link.spec.profile].get(name)
        return None if hz is None else 1.0 / hz

    def set_interval(self, link_index: int, name: str, interval: float | None) -> None:
        streams = self.streams[link_index]
        if interval is None:
            streams.pop(name, None)
        else:
            interval = max(interval, self.sim.dt)
            old = streams.get(name)
            streams[name] = _Stream(interval, self.sim.time if old is None else min(old.due, self.sim.time + interval))
        self._next_due_time = min(st.due for s in self.streams for st in s.values())

    def _emit_due(self) -> None:
        """Send every stream that is due, building each message once for all links."""
        t = self.sim.time + 0.5 * self.sim.dt
        built: dict[str, tuple[bytes, int]] = {}
        next_due = float("inf")
        for i, (link, streams) in enumerate(zip(self.links, self.streams, strict=True)):
            for name, st in streams.items():
                if st.due <= t:
                    packed = built.get(name)
                    if packed is None:
                        msg = self.telemetry.builders[name]()
                        packed = built[name] = (pack_template(msg), msg.crc_extra)
                    link.queue_frame(*packed)
                    st.due += st.interval
                    if st.due < t:  # fell behind (interval shorter than a chunk): do not burst
                        st.due = t + st.interval
                    if name == "HEARTBEAT":
                        self._last_hb_wall[i] = time.monotonic()
                if st.due < next_due:
                    next_due = st.due
        self._next_due_time = next_due

    def send_all(self, msg: M.MAVLink_message) -> None:
        packed = pack_template(msg)
        for link in self.links:
            link.queue_frame(packed, msg.crc_extra)

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    def _heartbeat_now(self, only_stale: bool) -> None:
        now = time.monotonic()
        packed = None
        for i, link in enumerate(self.links):
            if only_stale and now - self._last_hb_wall[i] < 1.0:
                continue
            if packed is None:
                msg = self.telemetry.heartbeat()
                packed = (pack_template(msg), msg.crc_extra)
            link.queue_frame(*packed)
            self._last_hb_wall[i] = now

    # ------------------------------------------------------------------ text
    def log(self, text: str) -> None:
        if self.cfg.log is not None:
            self.cfg.log(f"[{self.sim.time:8.2f}s] {text}")

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT on every link; texts over 50 characters are sent in chunks (MAVLink 2 id/chunk_seq)."""
        self.log(text)
        raw = text.encode("ascii", "replace")
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)] or [b""]
        msg_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            msg_id = self._text_id
        for k, c in enumerate(chunks):
            self.send_all(M.MAVLink_statustext_message(severity, c, msg_id, k))

    # ------------------------------------------------------------------ time control
    def note_setpoint(self) -> None:
        """A setpoint arrived: in lockstep it grants one more control period."""
        if not self.cfg.lockstep:
            return
        self._last_setpoint_wall = time.monotonic()
        self._free_anchor = None
        self.granted_steps = max(self.granted_steps, self.sim.steps) + self.period_steps

    def _allowed_steps(self, now: float) -> int:
        """How many physics steps the simulation may have made by wall time ``now``.

        speed mode: ``speed * (now - anchor)`` of simulated time since the anchor; if the simulation
        falls more than 0.25 wall seconds behind, the anchor moves (it runs flat out, no catch-up burst).
        lockstep: the steps granted by setpoints; if ``lockstep_timeout`` > 0 and no setpoint came
        for that long, the simulation free-runs at real time until the next setpoint.
        """
        sim, cfg = self.sim, self.cfg
        if not cfg.lockstep:
            wall0, steps0 = self._anchor
            allowed = steps0 + int(cfg.speed * (now - wall0) / sim.dt)
            if allowed - sim.steps > cfg.speed * 0.25 / sim.dt:
                self._anchor = (now, sim.steps)
                allowed = sim.steps + cfg.max_chunk_steps
            return allowed
        idle_since = self._last_setpoint_wall if self._last_setpoint_wall is not None else self._start_wall
        if cfg.lockstep_timeout > 0 and now - idle_since > cfg.lockstep_timeout:
            if self._free_anchor is None:
                self._free_anchor = (now, sim.steps)
            wall0, steps0 = self._free_anchor
            return max(self.granted_steps, steps0 + int((now - wall0) / sim.dt))
        return self.granted_steps

    def _wait_time(self, now: float) -> float:
        """Wall seconds to block in select before the simulation may advance again."""
        if self.cfg.lockstep:
            return 0.02
        wall0, steps0 = self._anchor
        t_next = wall0 + (self.sim.steps + 1 - steps0) * self.sim.dt / self.cfg.speed
        return min(0.05, max(0.0, t_next - now))

    # ------------------------------------------------------------------ main loop
    def request_stop(self) -> None:
        self._stop = True

    def _poll(self, timeout: float) -> None:
        try:
            ready, _, _ = select.select(self.links, [], [], timeout)
        except InterruptedError:
            return
        for link in ready:
            i = self.links.index(link)
            for msg in link.receive():
                if msg.get_type() in FORWARDED and (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1):
                    self._forward(i, msg)
                try:
                    self.handlers.handle(i, msg)
                except Exception as e:  # noqa: BLE001 - one bad message must never stop the vehicle
                    self.statustext(f"sitl: error handling {msg.get_type()}: {e}"[:200], M.MAV_SEVERITY_ERROR)

    def _forward(self, from_index: int, msg: M.MAVLink_message) -> None:
        """As PX4's ``-f`` links do: pass a companion's STATUSTEXT on to the other links, unchanged,
        so a ground station sees e.g. ARMOR's attack alerts."""
        raw = msg.get_msgbuf()
        for j, other in enumerate(self.links):
            if j != from_index:
                other.queue_raw(raw)

    def _after_chunk(self) -> None:
        sim, ap = self.sim, self.sim.autopilot
        while ap.events:
            ev = ap.events.popleft()
            self.statustext(ev, M.MAV_SEVERITY_WARNING if ev.startswith("Failsafe") else M.MAV_SEVERITY_INFO)
            if ev.startswith("Failsafe: offboard"):
                self.handlers.offboard_loss_action()
        for kind, spec in self.announcer.update(sim.schedule, sim.attack_time()):
            if kind == "start":
                self.statustext(f"ATTACK START {describe(spec)}", M.MAV_SEVERITY_WARNING)
            else:
                self.statustext(f"ATTACK END {spec.sensor} {spec.pattern}", M.MAV_SEVERITY_WARNING)
                if spec is self.param_attack:
                    self.param_attack = None
                    self.handlers.param_changed_internally("ATK_ENABLE", 0.0)
        self._safety_timers()
        state = (ap.armed, ap.mode)
        if state != self._last_state:  # a mode or arming change shows in a heartbeat at once
            self._last_state = state
            self._heartbeat_now(only_stale=False)

    def _safety_timers(self) -> None:
        """COM_DISARM_PRFLT (armed on the ground, no takeoff) and battery accounting."""
        sim, ap = self.sim, self.sim.autopilot
        if ap.armed:
            self._armed_time += sim.dt * self._last_chunk
        limit = self.params["COM_DISARM_PRFLT"]
        if ap.armed and ap.landed and ap.mode not in (Mode.TAKEOFF, Mode.OFFBOARD, Mode.LAND) and limit > 0:
            if self._armed_ground_since is None:
                self._armed_ground_since = sim.time
            elif sim.time - self._armed_ground_since > limit:
                ap.disarm()
                self._armed_ground_since = None
                self.statustext("Disarmed: no takeoff within COM_DISARM_PRFLT", M.MAV_SEVERITY_WARNING)
        else:
            self._armed_ground_since = None

    def battery_remaining(self) -> int:
        return max(0, int(100 - self._armed_time / 12.0))  # a 20-minute battery

    def run(self) -> None:
        sim, cfg = self.sim, self.cfg
        self._start_wall = time.monotonic()
        self._anchor = (self._start_wall, sim.steps)
        self._last_chunk = 0
        end_steps = None if cfg.duration is None else round(cfg.duration / sim.dt)
        self._heartbeat_now(only_stale=False)
        self._emit_due()
        while not self._stop:
            now = time.monotonic()
            allowed = self._allowed_steps(now)
            if end_steps is not None:
                if sim.steps >= end_steps:
                    break
                allowed = min(allowed, end_steps)
            if allowed > sim.steps:
                self._poll(0.0)
                self.flush()  # acks go out before the next chunk
                to_due = self._next_due_time - sim.time
                n = min(allowed - sim.steps, cfg.max_chunk_steps, max(1, int(to_due / sim.dt + 0.5)))
                sim.step(n)
                self._last_chunk = n
                self.stats["chunks"] += 1
                self._after_chunk()
                self._emit_due()
            else:
                self.flush()
                self._poll(self._wait_time(now))
            self._heartbeat_now(only_stale=True)
            self.flush()
        self.stats["wall"] = time.monotonic() - self._start_wall

    def summary(self) -> str:
        wall = max(self.stats["wall"], 1e-9)
        sent = ", ".join(f"{lk.spec.name} sent {lk.sent} recv {lk.received} bad {lk.bad}" for lk in self.links)
        return (f"simulated {self.sim.time:.2f} s in {wall:.2f} s wall (x{self.sim.time / wall:.2f}); {sent}")

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.sim.close()

    # ------------------------------------------------------------------ helpers for handlers
    def set_autopilot_param(self, **changes) -> None:
        ap = self.sim.autopilot
        ap.params = replace(ap.params, **changes)

    def set_horizontal_speed(self, value: float) -> None:
        """The position loop's horizontal speed limit (the airframe gains' ``max_vel_xy``)."""
        ap = self.sim.autopilot
        ap.g = replace(ap.g, max_vel_xy=float(value))


def stdout_log(line: str) -> None:
    print(line, flush=True)
