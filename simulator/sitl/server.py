"""The SITL run loop: one process, one thread, physics in short chunks between socket polls.

Time: simulated time advances in whole physics steps. With ``speed`` it tracks ``speed`` times
the wall clock (as fast as it can when it cannot keep up); with ``lockstep`` it advances only as
the controller sends setpoints (see :class:`~simulator.sitl.pacing.Pacer` and the README). Every
message timestamp (``time_boot_ms``, ``time_usec``) is simulated time.

I/O never waits for physics to finish more than one chunk: the loop polls every socket between
chunks of at most ``max_chunk_steps`` physics steps (1/30 s simulated, about 1 ms of CPU), and
while the simulation has nothing to do it blocks in ``select`` on the sockets, so commands and
parameter requests are answered at once. Heartbeats go out at 1 Hz of simulated time and at
least once a wall-clock second, so a stalled lockstep never looks like a lost link.

Input: each pass reads at most ``MAX_DATAGRAMS_PER_PASS`` datagrams per link, within a
:class:`~simulator.sitl.receive_budget.ReceiveBudget`, so a flood cannot take the simulation's time.
Refused input is counted (``state.refusals``), announced at most once a second, and listed in
:meth:`SitlServer.summary`. A simulation whose state stops being finite ends the run with
``NonFiniteStateError`` (a ValueError: the command line reports it in one line).
"""

from __future__ import annotations

import select
import time

from pymavlink.dialects.v20 import common as mavlink

from simulator.sitl.config import DEFAULT_HOME, SitlConfig, default_links
from simulator.sitl.fronts import FRONTS
from simulator.sitl.pacing import Pacer
from simulator.sitl.receive_budget import ReceiveBudget
from simulator.sitl.refusals import LINK_KINDS
from simulator.sitl.transport import COMPONENT_ID, SYSTEM_ID, Outbox, UdpLink, pack_template

M = mavlink
FORWARDED = frozenset({"STATUSTEXT"})  # message types passed on between links (PX4 forwards all with -f)
HEARTBEAT_WALL = 1.0  # s: every link gets a heartbeat at least this often in wall time

__all__ = ["DEFAULT_HOME", "SitlConfig", "SitlServer", "default_links", "stdout_log"]


class SitlServer:
    def __init__(self, cfg: SitlConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        front = FRONTS[cfg.dialect]
        self.state = front.build(cfg)
        self.sim = self.state.sim
        self.messages = front.messages(self.state)
        self.links: list[UdpLink] = []
        try:
            for spec in cfg.links:
                self.links.append(front.link(spec, self.state.refusals))
        except OSError:
            self.close()
            raise
        self.out = Outbox(self.links, lambda: self.sim.time, cfg.log)
        self.pacer = Pacer(cfg, self.sim.dt)
        self.handlers = front.handlers(self.state, self.messages, self.out,
                                       on_setpoint=lambda: self.pacer.note_setpoint(self.sim.steps),
                                       link_names=[lk.spec.name for lk in self.links])
        self.after_chunk = front.events(self.state)
        self.budget = ReceiveBudget()
        self._reported_drops = 0
        self._first = 0
        self._stop = False
        self._last_hb_wall = [0.0] * len(self.links)
        self._last_state: tuple = ()
        self.stats = {"chunks": 0, "wall": 0.0}

    # ------------------------------------------------------------------ sending
    def _emit_due(self) -> None:
        """Send every stream that is due, building each message once for all links."""
        t = self.sim.time + 0.5 * self.sim.dt
        builders = self.messages.builders
        built: dict[str, tuple[bytes, int]] = {}
        next_due = float("inf")
        withheld = self.state.boot.withheld(self.sim.time)  # still booting: no position estimate yet
        for i, (link, streams) in enumerate(zip(self.links, self.state.streams.per_link, strict=True)):
            for name, st in streams.items():
                if st.due <= t:
                    if name not in withheld:
                        packed = built.get(name)
                        if packed is None:
                            msg = builders[name]()
                            packed = built[name] = (pack_template(msg), msg.crc_extra)
                        link.queue_frame(*packed)
                    st.due += st.interval
                    if st.due < t:  # fell behind (interval shorter than a chunk): do not burst
                        st.due = t + st.interval
                    if name == "HEARTBEAT":
                        self._last_hb_wall[i] = time.monotonic()
                if st.due < next_due:
                    next_due = st.due
        self.state.streams.next_due = next_due

    def _heartbeat_now(self, only_stale: bool) -> None:
        now = time.monotonic()
        packed = None
        for i, link in enumerate(self.links):
            if only_stale and now - self._last_hb_wall[i] < HEARTBEAT_WALL:
                continue
            if packed is None:
                msg = self.messages.heartbeat()
                packed = (pack_template(msg), msg.crc_extra)
            link.queue_frame(*packed)
            self._last_hb_wall[i] = now

    # ------------------------------------------------------------------ main loop
    def request_stop(self) -> None:
        self._stop = True

    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` for input, then handle what the receive budget allows."""
        if self.budget.wait() > 0.0:  # flooded: let the simulation have its time
            time.sleep(min(timeout, self.budget.wait()))
            return
        try:
            ready, _, _ = select.select(self.links, [], [], timeout)
        except InterruptedError:
            return
        if not ready:
            return
        started = time.monotonic()
        deadline = self.budget.deadline()
        if deadline is None:
            return
        self._first = (self._first + 1) % len(ready)  # no link is always served last under a flood
        for link in ready[self._first:] + ready[:self._first]:
            i = self.links.index(link)
            for msg in link.receive(deadline=deadline):
                self._handle(i, msg)
        self.budget.spend(time.monotonic() - started)
        self._report_link_drops()

    def _handle(self, i: int, msg) -> None:
        if msg.get_type() in FORWARDED and (msg.get_srcSystem(), msg.get_srcComponent()) != (SYSTEM_ID, COMPONENT_ID):
            # as PX4's -f links: a companion's STATUSTEXT (e.g. ARMOR's alerts) reaches the ground station
            self.out.forward(i, msg.get_msgbuf())
        try:
            self.handlers.handle(i, msg)
        except Exception as e:  # noqa: BLE001 - one bad message must never stop the vehicle
            self.handlers.link = i
            self.handlers.refuse("error", msg.get_type(), f"sitl: error handling {msg.get_type()}: {e}"[:200])

    def _report_link_drops(self) -> None:
        """A STATUSTEXT (at most once a wall second) when the links dropped datagrams or frames."""
        totals = self.state.refusals.totals
        dropped = sum(totals[k] for k in LINK_KINDS)
        if dropped != self._reported_drops and self.state.refusals.report_due("link drops"):
            self._reported_drops = dropped
            counts = ", ".join(f"{totals[k]} {k}" for k in LINK_KINDS)
            self.out.statustext(f"input dropped: {counts}", M.MAV_SEVERITY_WARNING)

    def _after_chunk(self, steps: int) -> None:
        self.after_chunk(self.state, self.out, steps)
        ap = self.sim.autopilot
        state = (ap.armed, ap.mode, self.state.front_mode)
        if state != self._last_state:  # a mode or arming change shows in a heartbeat at once
            self._last_state = state
            self._heartbeat_now(only_stale=False)

    def wait_for_client(self) -> bool:
        """Block until a client is on the first link (ArduPilot SITL's start), or a stop; whether one came."""
        first = self.links[0]
        accept = getattr(first, "accept", None)
        if accept is None:
            return True
        while not self._stop and not accept():
            try:
                select.select([first], [], [], 0.2)
            except InterruptedError:
                pass
        return not self._stop

    def run(self) -> None:
        sim, cfg, pacer, streams = self.sim, self.cfg, self.pacer, self.state.streams
        if cfg.wait_for_client and not self.wait_for_client():
            return
        start_wall = time.monotonic()
        pacer.start(start_wall, sim.steps)
        end_steps = None if cfg.duration is None else round(cfg.duration / sim.dt)
        self._heartbeat_now(only_stale=False)
        self._emit_due()
        try:
            while not self._stop:
                now = time.monotonic()
                allowed = pacer.allowed_steps(now, sim.steps)
                if end_steps is not None:
                    if sim.steps >= end_steps:
                        break
                    allowed = min(allowed, end_steps)
                if allowed > sim.steps:
                    self._poll(0.0)
                    self.out.flush()  # acks go out before the next chunk
                    to_due = streams.next_due - sim.time
                    n = min(allowed - sim.steps, cfg.max_chunk_steps, max(1, int(to_due / sim.dt + 0.5)))
                    sim.step(n)
                    self.stats["chunks"] += 1
                    self._after_chunk(n)
                    self._emit_due()
                else:
                    self.out.flush()
                    self._poll(pacer.wait_time(now, sim.steps))
                self._heartbeat_now(only_stale=True)
                self.out.flush()
        finally:
            self.stats["wall"] = time.monotonic() - start_wall

    def summary(self) -> str:
        """Simulated and wall time, per-link traffic (``bad``: dropped before any handler), refused input."""
        wall = max(self.stats["wall"], 1e-9)
        sent = ", ".join(f"{lk.spec.name} sent {lk.sent} recv {lk.received} bad {lk.bad}" for lk in self.links)
        return (f"simulated {self.sim.time:.2f} s in {wall:.2f} s wall (x{self.sim.time / wall:.2f}); {sent}; "
                f"{self.state.refusals.summary()}; receive budget exhausted {self.budget.exhausted} times")

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.sim.close()


def stdout_log(line: str) -> None:
    print(line, flush=True)
