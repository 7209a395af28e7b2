"""The running service: start-up checks, the composed loop, its sinks, signals and exit."""
