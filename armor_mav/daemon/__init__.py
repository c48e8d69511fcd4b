"""The companion-computer daemon behind ``armor-mav connect``.

- :mod:`.service` - the shell: wires the parts below together on one asyncio loop
- :mod:`.config` - what one run is told (:class:`~.config.DaemonConfig`)
- :mod:`.phases` - phases and exit codes
- :mod:`.connection` - connection strings and the non-blocking pymavlink connection
- :mod:`.autopilot_modes` - PX4 / ArduPilot flight modes
- :mod:`.vehicle_state` - what is known about the vehicle, updated message by message
- :mod:`.geodesy` - geodetic <-> local NED as PX4 projects it
- :mod:`.tick` - the control tick, without I/O
- :mod:`.mission` - the async mission sequence; :mod:`.waiting` - what it awaits
- :mod:`.guard` - the hold-guard thread and the watchdog
- :mod:`.sender` - everything sent, and the setpoint encoders
- :mod:`.timesync` - MAVLink TIMESYNC
- :mod:`.recorder` - what goes into the flight log
- :mod:`.records` - the typed log topics and their JSON schemas
- :mod:`.safety` - checks between controller and autopilot (hold setpoints)
- :mod:`.alerts` - online attack alerts from the encoder's attack head and sigma
- :mod:`.controller_adapter` - loading a controller by name
"""
