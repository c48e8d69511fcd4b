"""The daemon decodes geodetic positions the way the SITL (and PX4's map projection) encodes them."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.geodesy import ned_from_geodetic
from armor_mav.daemon.vehicle_state import decode_truth
from simulator.sitl.geo import GeoOrigin

ORIGINS = [GeoOrigin(47.397742, 8.545594, 488.0), GeoOrigin(-33.8688, 151.2093, 12.0), GeoOrigin(64.1, -21.9, 30.0)]
POINTS = [(1000.0, 0.0, 0.0), (0.0, 1000.0, 0.0), (-707.1, 707.1, -40.0), (1000.0, -1000.0, -120.0)]


@pytest.mark.parametrize("origin", ORIGINS)
def test_sitl_forward_then_daemon_inverse_is_the_identity(origin):
    """Within a millimetre at a kilometre (a 6,378,137 m radius would be off by over a metre)."""
    ref = (origin.lat, origin.lon, origin.alt)
    for ned in POINTS:
        back = ned_from_geodetic(*origin.to_global(*ned), ref)
        assert np.max(np.abs(back - ned)) < 1e-3, (ned, back)


def test_logged_ground_truth_is_the_sitls_position():
    """Through HIL_STATE_QUATERNION (lat/lon in 1e-7 degrees, alt in mm): the wire's resolution, about a centimetre."""
    origin = ORIGINS[0]
    ned = (812.0, -433.0, -25.0)
    lat, lon, alt = origin.to_global(*ned)
    m = mavlink.MAVLink_hil_state_quaternion_message(0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(lat * 1e7),
                                                     int(lon * 1e7), int(alt * 1000), 150, -20, 5, 0, 0, 0, 0, 0)
    rec = decode_truth(m, (origin.lat, origin.lon, origin.alt))
    assert rec is not None and rec.source == "HIL_STATE_QUATERNION"
    assert np.max(np.abs(np.asarray(rec.pos) - ned)) < 0.02, rec.pos
    assert rec.vel == [1.5, -0.2, 0.05] and rec.euler == [0.0, 0.0, 0.0]
    assert decode_truth(m, None) is None  # no reference point yet
