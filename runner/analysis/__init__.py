"""log -> numbers: step-response metrics and parameter sweeps (Monte Carlo, grids) over runs."""
