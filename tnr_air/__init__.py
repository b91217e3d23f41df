"""tnr-air: visual teach-and-repeat autopilot companion for drones."""

__version__ = "0.1.0"
