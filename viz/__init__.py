"""Showing results: the Rerun replay keyed by chainage, and static report
figures.  Nothing here computes an estimate."""
