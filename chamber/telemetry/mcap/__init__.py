"""Telemetry in MCAP files: the writer, the reader and the log tools."""
