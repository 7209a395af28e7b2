"""The running service: `chamber run`, `demo`, `check-config` and `safe-off`.

- ``run``: the checks, the composed loop, and one run from its start to its exit status;
- ``startup``: what is checked before anything starts, a device that would not open, the
  probe;
- ``sinks``: the telemetry (zenoh, MCAP) behind one queue;
- ``signals``: SIGTERM and SIGINT while it runs;
- ``console``: the lines on stdout and systemd's status line;
- ``demo``: the demo's defaults and its dashboard process;
- ``safe_off``: the actuators made safe without running anything.
"""
