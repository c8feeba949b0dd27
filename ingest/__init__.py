"""Raw telemetry in, canonical recordings out.

``ingest`` reads the files a TRV's data-acquisition system writes (one
reader module per format in :mod:`ingest.readers`), converts mapped channels
to SI with :mod:`ingest.units`, keeps every other channel untouched, and
writes the run folder (Parquet, later MCAP) atomically.
"""
