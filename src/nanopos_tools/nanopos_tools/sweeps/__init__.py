"""Robustness sweeps and Monte Carlo runs (issue #15): the sweep file (`spec`), the evaluation of
one point on a worker (`point`), the results table and plots (`report`). The runner that
distributes the points over Dask is `nanopos_tools.sweep`."""
