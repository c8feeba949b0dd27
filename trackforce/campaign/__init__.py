"""Campaigns: a manifest of runs (:mod:`.manifest`), step keys that make a
campaign resumable (:mod:`.keys`), the per-run steps as Dask tasks
(:mod:`.steps`) and the runner that schedules them (:mod:`.runner`).
``trackforce run`` is :func:`trackforce.stages.run.run_campaign`."""
