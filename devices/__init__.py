"""trimouse devices: sources of mouse reports (evdev, recordings, CSV, serial, simulator)
and the framer that turns their asynchronous reports into fixed-period frames.

May import :mod:`estimator` (types, parameters); nothing above it.
"""
