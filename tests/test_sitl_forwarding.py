"""The SITL forwards a companion's STATUSTEXT to the ground-station link, as PX4's ``-f`` links do."""

from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Sitl, wait_for


def test_companion_statustext_reaches_the_gcs_unchanged(tmp_path):
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "1")
    api = sitl.connect("api", source_system=1, source_component=191)  # a companion on the vehicle
    gcs = sitl.connect("gcs", source_system=255, source_component=190)
    try:
        text = b"ARMOR: GPS spoofing suspected (p=0.93)"
        for _ in range(3):  # UDP: a couple of tries until the SITL knows where the gcs listens
            api.mav.statustext_send(mavlink.MAV_SEVERITY_WARNING, text)
            m = wait_for(gcs, "STATUSTEXT", lambda m: m.text.startswith("ARMOR:"), timeout=2.0)
            if m is not None:
                break
        assert m is not None, sitl.log()
        assert m.text == text.decode() and m.get_srcComponent() == 191 and m.get_srcSystem() == 1
        # the autopilot's own STATUSTEXTs are not echoed back to the companion as forwarded copies
        api.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"ARMOR: hello")
        back = wait_for(api, "STATUSTEXT", lambda m: m.get_srcComponent() == 191, timeout=1.5)
        assert back is None
    finally:
        api.close()
        gcs.close()
        sitl.stop()
