"""PX4 ULog (``.ulg``) -> :class:`~armor_mav.log_import.common.Source`, read with ``pyulog`` (extra ``logs``).

Topics used (first instance, ``multi_id`` 0): ``vehicle_local_position`` and ``vehicle_attitude`` for O_t,
``vehicle_angular_velocity`` (else ``sensor_combined``'s gyro) for its rates; for E_t ``sensor_combined`` (imu),
``vehicle_magnetometer`` (mag), ``vehicle_gps_position`` / ``sensor_gps`` (gps), ``vehicle_air_data`` (baro),
``estimator_status`` (ekf), ``vehicle_optical_flow`` / ``optical_flow`` (flow); ground truth from
``vehicle_local_position_groundtruth`` (with ``vehicle_attitude_groundtruth`` and
``vehicle_global_position_groundtruth`` where logged). Times are the ULog timestamps in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import evidence as ev
from armor_mav.daemon.geodesy import ned_from_geodetic
from armor_mav.log_import.common import Series, Source, euler_from_quaternion, syslog_level

GPS_TOPICS = ("vehicle_gps_position", "sensor_gps")
FLOW_TOPICS = ("vehicle_optical_flow", "optical_flow")


def _open(path: Path) -> Any:
    try:
        from pyulog import ULog
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("armor-mav import of a ULog needs pyulog: pip install 'armor-mav[logs]'",
                                  name="pyulog") from e
    return ULog(str(path))


def _topic(ulog: Any, name: str) -> dict[str, np.ndarray] | None:
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0 and len(d.data.get("timestamp", ())):
            return d.data
    return None


def _cols(d: dict[str, np.ndarray], *names: str) -> np.ndarray:
    return np.stack([np.asarray(d[n], dtype=float) for n in names], axis=1)


def _seconds(d: dict[str, np.ndarray]) -> np.ndarray:
    return np.asarray(d["timestamp"], dtype=float) * 1e-6


def _euler(d: dict[str, np.ndarray]) -> np.ndarray:
    return euler_from_quaternion(*(np.asarray(d[f"q[{i}]"], dtype=float) for i in range(4)))


def _gps_fix(d: dict[str, np.ndarray]) -> np.ndarray:
    """lat (deg), lon (deg), alt (m AMSL): newer PX4 logs floats in degrees, older integers in 1e-7 deg and mm."""
    if "latitude_deg" in d:
        return _cols(d, "latitude_deg", "longitude_deg", "altitude_msl_m")
    return _cols(d, "lat", "lon", "alt") * np.array([1e-7, 1e-7, 1e-3])


def version_string(release: int) -> str:
    """``ver_sw_release`` (0xMMmmppTT) as ``major.minor.patch``."""
    return f"{(release >> 24) & 0xFF}.{(release >> 16) & 0xFF}.{(release >> 8) & 0xFF}"


def vehicle_type_name(mav_type: Any) -> str | None:
    try:
        return mavlink.enums["MAV_TYPE"][int(mav_type)].name
    except (KeyError, TypeError, ValueError):
        return None


def read(path: str | Path) -> Source:
    """A ULog's content; what it lacks is listed in ``missing``."""
    path = Path(path)
    ulog = _open(path)
    missing: list[str] = []
    lp = _topic(ulog, "vehicle_local_position")
    att = _topic(ulog, "vehicle_attitude")
    if lp is None or att is None:
        raise ValueError(f"{path}: no vehicle_local_position or vehicle_attitude: cannot build O_t")
    local = Series(_seconds(lp), _cols(lp, "x", "y", "z", "vx", "vy", "vz"), "vehicle_local_position")
    attitude = Series(_seconds(att), _euler(att), "vehicle_attitude")
    src = Source("ulog", path, local, attitude)
    sc = _topic(ulog, "sensor_combined")
    av = _topic(ulog, "vehicle_angular_velocity")
    if av is not None:
        src.rates = Series(_seconds(av), _cols(av, "xyz[0]", "xyz[1]", "xyz[2]"), "vehicle_angular_velocity")
    elif sc is not None:
        src.rates = Series(_seconds(sc), _cols(sc, "gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]"), "sensor_combined")
    else:
        missing.append("vehicle_angular_velocity")
    if sc is not None:
        imu = _cols(sc, *(f"accelerometer_m_s2[{i}]" for i in range(3)), *(f"gyro_rad[{i}]" for i in range(3)))
        src.evidence["imu"] = Series(_seconds(sc), imu, "sensor_combined")
    else:
        missing.append("sensor_combined")
    mag = _topic(ulog, "vehicle_magnetometer")
    if mag is not None:
        tm = _seconds(mag)
        idx = np.maximum(attitude.latest(tm), 0)  # tilt compensation with the attitude of the time
        field = _cols(mag, *(f"magnetometer_ga[{i}]" for i in range(3)))
        heading = [ev.heading_from_mag(tuple(f), float(attitude.v[j, 0]), float(attitude.v[j, 1]))
                   for f, j in zip(field, idx, strict=True)]
        src.evidence["mag"] = Series(tm, np.array(heading), "vehicle_magnetometer")
    else:
        missing.append("vehicle_magnetometer")
    ref = None
    if all(k in lp for k in ("ref_lat", "ref_lon", "ref_alt")):
        good = np.flatnonzero(np.asarray(lp.get("xy_global", np.ones(len(local.t))), dtype=bool))
        if len(good):
            j = good[-1]
            ref = (float(lp["ref_lat"][j]), float(lp["ref_lon"][j]), float(lp["ref_alt"][j]))
    gps_name = next((n for n in GPS_TOPICS if _topic(ulog, n) is not None), None)
    if gps_name is None:
        missing.append(" / ".join(GPS_TOPICS))
    else:
        g = _topic(ulog, gps_name)
        tg, fix = _seconds(g), _gps_fix(g)
        src.fix = Series(tg, fix, gps_name)
        if ref is None:
            missing.append("local position origin (ref_lat/ref_lon/ref_alt): no E_t gps")
        else:
            ok = np.asarray(g["fix_type"]) >= mavlink.GPS_FIX_TYPE_3D_FIX
            ned = np.array([ned_from_geodetic(*f, ref) if k else np.full(3, math.nan) for f, k in zip(fix, ok,
                                                                                                      strict=True)])
            vel = np.where(ok[:, None], _cols(g, "vel_n_m_s", "vel_e_m_s"), math.nan)
            src.evidence["gps"] = Series(tg, np.hstack([ned, vel]), gps_name)
    air = _topic(ulog, "vehicle_air_data")
    if air is not None and ref is not None:
        src.evidence["baro"] = Series(_seconds(air), -(np.asarray(air["baro_alt_meter"], float) - ref[2]),
                                      "vehicle_air_data")
    else:
        missing.append("vehicle_air_data" if air is None else "local position origin: no E_t baro")
    est = _topic(ulog, "estimator_status")
    if est is not None:
        flags = np.asarray(est.get("solution_status_flags", np.zeros(len(est["timestamp"]))), dtype=np.int64)
        vals = [ev.ekf_values(float(a), float(b), float(c), float(d), int(f)) for a, b, c, d, f in
                zip(est["vel_test_ratio"], est["pos_test_ratio"], est["hgt_test_ratio"], est["hagl_test_ratio"],
                    flags, strict=True)]
        src.evidence["ekf"] = Series(_seconds(est), np.array(vals), "estimator_status")
    else:
        missing.append("estimator_status")
    flow_name = next((n for n in FLOW_TOPICS if _topic(ulog, n) is not None), None)
    if flow_name is None:
        missing.append(" / ".join(FLOW_TOPICS))
    else:
        src.evidence["flow"] = _flow(_topic(ulog, flow_name), flow_name)
    src.truth = _truth(ulog)
    if src.truth is None:
        missing.append("vehicle_local_position_groundtruth (no ground truth)")
    src.texts = [(m.timestamp * 1e-6, syslog_level(int(m.log_level) - ord("0")), m.message)
                 for m in ulog.logged_messages]
    info = ulog.msg_info_dict
    params = dict(ulog.initial_parameters)
    src.info = {"autopilot": str(info.get("sys_name", "PX4")), "hardware": info.get("ver_hw"),
                "version": version_string(int(info["ver_sw_release"])) if "ver_sw_release" in info else None,
                "git_hash": info.get("ver_sw"), "mav_type": params.get("MAV_TYPE"),
                "vehicle_type": vehicle_type_name(params.get("MAV_TYPE")), "sys_autostart": params.get("SYS_AUTOSTART"),
                "log_start_s": ulog.start_timestamp * 1e-6, "log_end_s": ulog.last_timestamp * 1e-6}
    src.parameters = params
    src.missing = missing
    return src


def _flow(d: dict[str, np.ndarray], name: str) -> Series:
    """E_t flow from either PX4 flow topic (integrated angles in rad over the integration time)."""
    if "pixel_flow[0]" in d:  # vehicle_optical_flow (PX4 1.13+)
        ix, iy, dt_us, dist = d["pixel_flow[0]"], d["pixel_flow[1]"], d["integration_timespan_us"], d["distance_m"]
    else:  # optical_flow (older)
        ix, iy, dt_us = d["pixel_flow_x_integral"], d["pixel_flow_y_integral"], d["integration_timespan"]
        dist = d["ground_distance_m"]
    q = np.asarray(d["quality"], dtype=float)
    rows = []
    for x, y, us, r, qual in zip(ix, iy, dt_us, dist, q, strict=True):
        ok = qual > 0 and r > 0
        vx, vy = ev.flow_body_velocity(float(x), float(y), int(us), float(r)) if ok else (math.nan, math.nan)
        rows.append((vx, vy, float(r), qual / ev.QUALITY_MAX))
    return Series(_seconds(d), np.array(rows), name)


def _truth(ulog: Any) -> Series | None:
    gt = _topic(ulog, "vehicle_local_position_groundtruth")
    if gt is None:
        return None
    t = _seconds(gt)
    pv = _cols(gt, "x", "y", "z", "vx", "vy", "vz")
    rest = np.full((len(t), 6), math.nan)
    ag = _topic(ulog, "vehicle_attitude_groundtruth")
    if ag is not None:
        s = Series(_seconds(ag), _euler(ag), "vehicle_attitude_groundtruth")
        j = s.latest(t)
        rest[j >= 0, 0:3] = s.v[j[j >= 0]]
    gg = _topic(ulog, "vehicle_global_position_groundtruth")
    if gg is not None:
        s = Series(_seconds(gg), _cols(gg, "lat", "lon", "alt"), "vehicle_global_position_groundtruth")
        j = s.latest(t)
        rest[j >= 0, 3:6] = s.v[j[j >= 0]]
    return Series(t, np.hstack([pv, rest]), "vehicle_local_position_groundtruth")
