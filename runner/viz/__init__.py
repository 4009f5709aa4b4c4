"""log -> pictures: the book's figures of a run (plot) and the physical system moving (animate)."""
