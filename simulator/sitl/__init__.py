"""A PX4-like MAVLink front over the simulation: ``armor-mav sitl`` (see README.md here)."""

from simulator.sitl.link import LinkSpec, parse_link
from simulator.sitl.server import DEFAULT_HOME, SitlConfig, SitlServer, default_links

__all__ = ["DEFAULT_HOME", "LinkSpec", "SitlConfig", "SitlServer", "default_links", "parse_link"]
