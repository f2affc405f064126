"""Write PX4 ULog files for tests with pyulog's own writer (ULog.write_ulog): an excerpt of a real log (fewer
topics, a shorter stretch), or a log with its parameters or topics changed. pyulog has no API to build a log from
nothing, so every file starts from a real one (fixtures/logs/px4_sample_excerpt.ulg, from PX4/pyulog's
test/sample.ulg, BSD-3-Clause) and keeps its message formats, as PX4's logger writes them."""

from __future__ import annotations

from pathlib import Path


def excerpt(src, dst, *, seconds: float, topics=("sensor_combined", "vehicle_attitude")) -> Path:
    """The first `seconds` of `topics` of the log `src`, with every parameter, written to `dst`."""
    from pyulog import ULog

    log = ULog(str(src), list(topics))
    start = min(int(d.data["timestamp"][0]) for d in log.data_list)
    for data in log.data_list:
        keep = data.data["timestamp"] < start + int(seconds * 1e6)
        data.data = {name: values[keep] for name, values in data.data.items()}
    log._changed_parameters = []  # noqa: SLF001 (pyulog keeps them private; its writer reads them)
    log._logged_messages = []  # noqa: SLF001
    log.write_ulog(str(dst))
    return Path(dst)


def rewrite(src, dst, *, params: dict | None = None, changes=(), drop_topics=(), edit=None) -> Path:
    """`src` with `params` set among its initial parameters, `changes` ((µs, name, value), ...) logged as parameter
    changes, the topics `drop_topics` left out, and `edit(name, data)` applied to each topic's columns."""
    from pyulog import ULog

    log = ULog(str(src))
    log._initial_parameters.update(params or {})  # noqa: SLF001
    log._changed_parameters = list(changes)  # noqa: SLF001
    log._data_list = [d for d in log.data_list if d.name not in drop_topics]  # noqa: SLF001
    for data in log.data_list:
        if edit is not None:
            edit(data.name, data.data)
    log.write_ulog(str(dst))
    return Path(dst)
