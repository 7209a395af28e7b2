"""Composition: the one place where a config ``type`` becomes a controller, a driver, a
scenario or a service. Everything above asks it; everything below takes plain values."""
