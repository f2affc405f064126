"""magcal: magnetometer calibration for sensor boards, from a plain terminal.

Importing the package has no side effect and loads neither numpy nor scipy (the command line starts fast).
BLAS threads are limited only while a fit runs (magcal.threads).
"""

DISTRIBUTION = "magcal-board"  # the name on the package index; the import package and the command are `magcal`


def __getattr__(name: str):
    # The version is read from the installed metadata on first use: importlib.metadata costs tens of milliseconds
    # to import, which `magcal --help` should not pay.
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version(DISTRIBUTION)
        except PackageNotFoundError:  # a source tree used without installing it: no metadata to read
            value = "0+unknown"
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module 'magcal' has no attribute {name!r}")
