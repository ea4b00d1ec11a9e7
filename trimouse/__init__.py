"""trimouse: dead reckoning from three optical mice.

One namespace on install: the core ``trimouse.estimator``, the report sources
``trimouse.devices`` and ``trimouse.calibration`` (source folders ``estimator/``,
``devices/`` and ``calibration/`` at the repository's top, mapped by pyproject.toml's
package-dir), and the application: the ``trimouse`` command and its pipelines
(``trimouse.cli``, ``trimouse.cmd_*``, ``trimouse.pipeline``, ``trimouse.live``), which no
library module imports.
"""

from importlib.metadata import version as _distribution_version

# The installed distribution's version (pyproject.toml's), so the command and the
# package can never disagree with what pip installed.
__version__: str = _distribution_version("trimouse")
