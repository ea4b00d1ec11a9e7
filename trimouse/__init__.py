"""trimouse application: the ``trimouse`` command and the live pipeline.

Imports estimator, devices and calibration; nothing imports it.
"""
