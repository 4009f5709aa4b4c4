"""The runtime: diagram loading and validation, scheduling, the step engine, logging, CLI."""


def read_log(path):
    """Read an MCAP log written by ``runner run``; see :func:`runner.log.reader.read_log`."""
    from runner.log.reader import read_log as _read_log

    return _read_log(path)


__all__ = ["read_log"]
