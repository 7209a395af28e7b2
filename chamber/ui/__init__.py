"""The operator's views: the rerun dashboard (live and replayed)."""
