"""MAVSDK (PyPI ``mavsdk`` 4.x, its bundled C++ core) flies ``armor-mav sitl`` as it would fly PX4 SITL."""

from __future__ import annotations

import asyncio
import math

import pytest

pytest.importorskip("mavsdk")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.failure import FailureAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.failure import FailureType, FailureUnit  # noqa: E402
from sitl_support import Sitl  # noqa: E402

from simulator.sitl import DEFAULT_HOME  # noqa: E402

SPEED = "4"


@pytest.fixture
def sitl(tmp_path):
    s = Sitl(tmp_path / "sitl.log", "--speed", SPEED, "--truth-on-companion", "--seed", "3")
    yield s
    s.stop()


async def _until(agen, predicate, timeout: float):
    async def run():
        async for v in agen:
            if predicate(v):
                return v
    return await asyncio.wait_for(run(), timeout)


def _north_east(lat: float, lon: float) -> tuple[float, float]:
    n, e, _ = DEFAULT_HOME.to_local(lat, lon, DEFAULT_HOME.alt)
    return n, e


async def _flight(port: int, spoof: bool) -> dict:
    """The standard MAVSDK offboard example sequence (with a GPS spoof while hovering at the goal)."""
    out: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        param = ParamAsync(system)
        await _until(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok, 15)
        await action.set_takeoff_altitude(5.0)
        out["takeoff_alt"] = await action.get_takeoff_altitude()
        await action.arm()
        await _until(tel.subscribe_armed(), bool, 5)
        await action.takeoff()
        await _until(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.6, 20)
        out["mode_after_takeoff"] = (await _until(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 10)).name
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 0.0))
        await offboard.start()
        out["mode_offboard"] = (await _until(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 5)).name
        await offboard.set_position_ned(PositionNedYaw(10.0, 0.0, -5.0, 0.0))
        pv = await _until(tel.subscribe_position_velocity_ned(), lambda p: p.position.north_m > 9.7, 20)
        out["reached_north"] = pv.position.north_m
        if spoof:
            await param.set_param_int("SYS_FAILURE_EN", 1)
            # MAVSDK's failure plugin reads SYS_FAILURE_EN once, when it is created (also against PX4)
            failure = FailureAsync(system)
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.WRONG, 0)
            await asyncio.sleep(16.0 / float(SPEED))  # 16 s simulated: the 10 m drift completes at 1 m/s
            pos, truth = await tel.position(), await tel.ground_truth()
            out["reported_ne"] = _north_east(pos.latitude_deg, pos.longitude_deg)
            out["truth_ne"] = _north_east(truth.latitude_deg, truth.longitude_deg)
            await failure.inject(FailureUnit.SENSOR_GPS, FailureType.OK, 0)
        else:
            truth = await tel.ground_truth()
            out["truth_ne"] = _north_east(truth.latitude_deg, truth.longitude_deg)
        await offboard.stop()
        out["mode_after_stop"] = (await _until(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD", 5)).name
        await action.land()
        await _until(tel.subscribe_in_air(), lambda a: not a, 30)
        await _until(tel.subscribe_armed(), lambda a: not a, 15)
        out["disarmed"] = True
    return out


def test_mavsdk_offboard_flight(sitl):
    r = asyncio.run(asyncio.wait_for(_flight(sitl.api_remote, spoof=False), 120))
    assert r["takeoff_alt"] == pytest.approx(5.0)
    assert "HOLD" in r["mode_after_takeoff"] and "OFFBOARD" in r["mode_offboard"] and "HOLD" in r["mode_after_stop"]
    n, e = r["truth_ne"]
    assert abs(n - 10.0) < 1.0 and abs(e) < 1.0, r
    assert r["disarmed"]
    log = sitl.log()
    for event in ("Armed", "Mode: takeoff", "Takeoff complete", "Mode: offboard", "Mode: land", "Disarmed"):
        assert event in log


def test_mavsdk_gps_spoof_through_failure_plugin(sitl):
    r = asyncio.run(asyncio.wait_for(_flight(sitl.api_remote, spoof=True), 120))
    (rn, re_), (tn, te) = r["reported_ne"], r["truth_ne"]
    # the vehicle keeps reporting the goal, while the spoof has dragged the true vehicle ~10 m south
    assert abs(rn - 10.0) < 2.0 and abs(re_) < 2.0, r
    assert math.hypot(rn - tn, re_ - te) > 6.0, r
    assert tn < 4.0, r
    log = sitl.log()
    assert "ATTACK START gps drift" in log and "ATTACK END gps" in log
    assert r["disarmed"]


def test_mavsdk_udpout_is_answered_at_its_own_address(sitl):
    """MAVSDK sending to the SITL's port (udpout) gets replies at its source address, as PX4 answers the last
    sender; nothing listens on the link's default remote port in this test."""

    async def run():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{sitl.api_bind}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            tel, param = TelemetryAsync(system), ParamAsync(system)
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            return (await _until(tel.subscribe_flight_mode(), lambda m: True, 5)).name

    assert asyncio.run(asyncio.wait_for(run(), 30)) == "HOLD"
