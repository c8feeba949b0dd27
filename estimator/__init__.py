"""Pure numerics: vehicle models, filters, distance resampling, metrics.

Nothing here imports an I/O library or touches a file: functions and small
classes on numpy arrays, SI units inside, millimetres for track geometry.
"""
