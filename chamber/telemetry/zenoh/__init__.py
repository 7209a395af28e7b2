"""Telemetry over zenoh: the session, the service's sink, the router and the client."""
