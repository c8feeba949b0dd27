"""Raw telemetry in, canonical recordings out.

``ingest`` reads the files a TRV's data-acquisition system writes (one
reader module per format in :mod:`ingest.readers`: CSV, TDMS, MDF4, MCAP),
applies the channel map (:mod:`ingest.assemble`: mapped channels to SI
through :mod:`ingest.units`, every other channel kept untouched, tables at
their own rates), and writes the run folder chunk by chunk and atomically
(:mod:`ingest.run_folder`, :mod:`ingest.run_writer`, the sink in
:mod:`ingest.run_sink`): Parquet
tables, ``recording.mcap`` (:mod:`ingest.mcap_writer`), the reference,
``channels.toml`` and ``run.json``; odometry channels of other tables are put
on the force clock (:mod:`ingest.force_clock`).  See docs/ingest.md.
"""
