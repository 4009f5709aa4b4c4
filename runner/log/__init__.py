"""step -> MCAP: the run log's writer (in a process of its own) and its reader.

Knows channels, rows and metadata, nothing of diagrams or of the engine.
"""
