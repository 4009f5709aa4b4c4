"""The `runner` command line: one module per command, exit codes and error printing in one place.

The top layer: it may import every layer below, and nothing imports it.
"""
