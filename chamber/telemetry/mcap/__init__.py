"""Telemetry in MCAP files: ``codec`` (what a log holds and how records become its
messages), ``writer`` (``McapSink``), ``reader`` (reading logs back, killed ones too) and
``tools`` (``chamber log``)."""
