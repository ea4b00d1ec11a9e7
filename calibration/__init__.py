"""trimouse calibration: the thesis's closed-form calibration, the least-squares
calibrator, UMBmark, and simulated calibration sets.

Installed as ``trimouse.calibration``; imports ``trimouse.estimator`` and
``trimouse.devices``, never the application (``trimouse.cli``, ``trimouse.cmd_*``).
"""
