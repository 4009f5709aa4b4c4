"""JSON -> Diagram: reading and validating a diagram file, its parameters, the block registry, the schedule.

The first layer of the runner: it knows the block library (``blocks``) and the error
types (:mod:`runner.errors`) and nothing of the engine, the log or the CLI.
"""
