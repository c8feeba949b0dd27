"""One module per command: a stage reads its folder, calls pure functions, writes."""
