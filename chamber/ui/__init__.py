"""The operator's views: the rerun dashboard, live and replayed.

- ``layout``: the entity tree, the series' styles and the blueprint.
- ``dashboard``: ``Dashboard``, the service's JSON payloads as Rerun entities.
- ``viewer``: where a recording goes (``Output``, ``Viewer``) and how long it is shown.
- ``live``: ``chamber dashboard``, fed from zenoh.
- ``replay``: ``chamber replay``, fed from an MCAP log.

The names below are the package's interface: what the command line (chamber.cli.main)
uses, and the free port and spawn grace its tests need.
"""

from chamber.ui.dashboard import Dashboard
from chamber.ui.live import DEFAULT_ENDPOINT, run_live
from chamber.ui.replay import mcap_records, run_replay
from chamber.ui.viewer import (
    RRD_MAGIC,
    SPAWN_GRACE_S,
    DashboardError,
    Output,
    StopOn,
    Viewer,
    free_port,
    keep_serving,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "RRD_MAGIC",
    "SPAWN_GRACE_S",
    "Dashboard",
    "DashboardError",
    "Output",
    "StopOn",
    "Viewer",
    "free_port",
    "keep_serving",
    "mcap_records",
    "run_live",
    "run_replay",
]
