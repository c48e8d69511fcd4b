"""A scripted ground station that spoofs GPS mid-flight, as a tester at QGroundControl would with PX4's
failure injection: ``SYS_FAILURE_EN = 1``, then ``MAV_CMD_INJECT_FAILURE`` (GPS, WRONG) some seconds after
the vehicle enters OFFBOARD, and (GPS, OK) some seconds later to end it.

Times are on the vehicle's clock (``time_boot_ms`` of what it streams), so a lockstep SITL that runs
faster or slower than real time gets the same flight. It runs as a thread beside the flight and records
what it sent, each command's acknowledgement and the vehicle time of each, for the demo to report.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.autopilot_modes import PX4, mode_name

GCS_SYSTEM, GCS_COMPONENT = 255, 190  # a ground station's ids, as QGroundControl uses


@dataclass
class SpoofPlan:
    """When to start and to end the GPS spoof, in vehicle seconds after OFFBOARD is first seen."""

    start_after_s: float = 8.0
    stop_after_s: float = 28.0


@dataclass
class GroundStationLog:
    offboard_at_s: float | None = None  # vehicle time OFFBOARD was first seen
    events: list[tuple[float, str]] = field(default_factory=list)  # (vehicle time, what happened)


class SpoofingGroundStation:
    """``with SpoofingGroundStation(port, plan) as gcs:`` during a flight; ``gcs.log`` afterwards.

    ``port``: the UDP port the SITL sends its ground-station link to (``SitlProcess.gcs_remote``)."""

    def __init__(self, port: int, plan: SpoofPlan | None = None) -> None:
        self.port, self.plan, self.log = port, plan or SpoofPlan(), GroundStationLog()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ground-station", daemon=True)
        self.error: str | None = None

    def __enter__(self) -> SpoofingGroundStation:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _note(self, t: float, text: str) -> None:
        self.log.events.append((t, text))

    def _run(self) -> None:
        try:
            link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=GCS_SYSTEM,
                                              source_component=GCS_COMPONENT)
        except OSError as e:
            self.error = f"ground station cannot listen on 127.0.0.1:{self.port}: {e}"
            return
        try:
            self._fly(link)
        finally:
            link.close()

    def _fly(self, link) -> None:
        t_vehicle, enabled, started, stopped = 0.0, False, False, False
        while not self._stop.is_set():
            m = link.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != 1:
                continue
            t_ms = getattr(m, "time_boot_ms", None)
            if isinstance(t_ms, int):
                t_vehicle = t_ms / 1000.0
            kind = m.get_type()
            if not enabled and kind == "HEARTBEAT":
                one = struct.unpack("<f", struct.pack("<i", 1))[0]  # PX4 sends integers byte-wise in the float
                link.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", one, mavlink.MAV_PARAM_TYPE_INT32)
                enabled = True
                self._note(t_vehicle, "PARAM_SET SYS_FAILURE_EN=1")
            elif kind == "HEARTBEAT" and self.log.offboard_at_s is None \
                    and mode_name(PX4, m.custom_mode) == "OFFBOARD":
                self.log.offboard_at_s = t_vehicle
                self._note(t_vehicle, "vehicle in OFFBOARD")
            elif kind == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_INJECT_FAILURE:
                result = "accepted" if m.result == mavlink.MAV_RESULT_ACCEPTED else f"refused ({m.result})"
                self._note(t_vehicle, f"INJECT_FAILURE {result}")
            t0 = self.log.offboard_at_s
            if t0 is None:
                continue
            if not started and t_vehicle >= t0 + self.plan.start_after_s:
                self._inject(link, mavlink.FAILURE_TYPE_WRONG)
                started = True
                self._note(t_vehicle, "sent INJECT_FAILURE GPS WRONG (spoof starts)")
            elif started and not stopped and t_vehicle >= t0 + self.plan.stop_after_s:
                self._inject(link, mavlink.FAILURE_TYPE_OK)
                stopped = True
                self._note(t_vehicle, "sent INJECT_FAILURE GPS OK (spoof ends)")

    @staticmethod
    def _inject(link, failure_type: int) -> None:
        link.mav.command_long_send(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0, mavlink.FAILURE_UNIT_SENSOR_GPS,
                                   failure_type, 0, 0, 0, 0, 0)

