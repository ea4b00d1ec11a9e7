"""Outputs of the application: written whole or not at all."""

from trimouse.estimator.atomic import atomic_write

__all__ = ["atomic_write"]
