"""Import autopilot logs (PX4 ULog, MAVLink tlog) into the project's MCAP flight-log layout.

Readers (:mod:`.ulog`, :mod:`.tlog`) turn a log into a :class:`.common.Source` (time series per quantity);
:func:`.common.write_mcap` builds O_t and E_t from it through :mod:`armor_mav.observation` and writes the
daemon's topics, so ``armor-mav replay`` and Foxglove read an imported flight like one of ours.
"""
