"""Fleet sizing and best-of-K planning on Dask: the sweep unit (layer 6)."""
