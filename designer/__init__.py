"""Offline designer: ESA network model, robust L-infinity synthesis and actuator selection."""
