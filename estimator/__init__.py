"""trimouse estimator: the core (parameters, records, kinematics, filters, gates).

This package imports nothing else of trimouse; ``devices``, ``calibration`` and the
``trimouse`` application build on it.
"""
