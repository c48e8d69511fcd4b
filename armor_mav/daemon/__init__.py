"""The companion-computer daemon behind ``armor-mav connect``.

- :mod:`.link` - connection strings, the non-blocking pymavlink link, PX4/ArduPilot modes
- :mod:`.telemetry` - what is known about the vehicle
- :mod:`.safety` - checks between controller and autopilot (hold setpoints)
- :mod:`.alerts` - online attack alerts from the encoder's attack head and sigma
- :mod:`.controller` - loading a controller by name
- :mod:`.service` - the asyncio service and its mission sequence
"""
