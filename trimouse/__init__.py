"""trimouse application: the ``trimouse`` command and the live pipeline.

Imports estimator, devices and calibration; nothing imports it.
"""

from importlib.metadata import version as _distribution_version

# The installed distribution's version (pyproject.toml's), so the command and the
# package can never disagree with what pip installed.
__version__: str = _distribution_version("trimouse")
