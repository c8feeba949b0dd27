"""One module per command: a stage reads the run folder, calls pure functions, writes."""
