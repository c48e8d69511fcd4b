"""A PX4-like MAVLink front over the simulation: ``armor-mav sitl`` (see README.md here)."""

from simulator.sitl.config import DEFAULT_HOME, SitlConfig, default_links
from simulator.sitl.server import SitlServer
from simulator.sitl.transport import LinkSpec, parse_link

__all__ = ["DEFAULT_HOME", "LinkSpec", "SitlConfig", "SitlServer", "default_links", "parse_link"]
