"""The real-time core: the loop (schedule and tick), modes, programs, safety, clocks,
persistence and sd_notify. It takes plain values and never reads the config."""
