"""``mavform campaign``: Monte Carlo evidence on Dask (issue 13)."""
