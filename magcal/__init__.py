"""magcal: magnetometer calibration for sensor boards, from a plain terminal.

Importing the package has no side effect and loads neither numpy nor scipy (the command line starts fast).
BLAS threads are limited only while a fit runs (magcal.threads).
"""

from importlib.metadata import PackageNotFoundError, version

DISTRIBUTION = "magcal-board"  # the name on the package index; the import package and the command are `magcal`

try:
    __version__ = version(DISTRIBUTION)
except PackageNotFoundError:  # a source tree used without installing it: no metadata to read
    __version__ = "0+unknown"
