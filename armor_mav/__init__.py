"""armor-mav: an attack-resilient RL offboard controller for MAVLink drones (ARMOR)."""

__version__ = "0.1.0"
