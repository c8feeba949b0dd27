"""One module per command.  A stage reads the run folder (``ingest.run_reader``),
calls the pure libraries (``estimator``, ``viz``) and writes its outputs
through ``schemas.atomic``; ``trackforce.cli`` parses the command line and
calls one stage function per command.  What several stages share (a run's
estimator inputs, the profile table, output-path checks) is in
:mod:`trackforce.stages.common`."""
