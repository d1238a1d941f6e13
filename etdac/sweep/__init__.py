"""Parameter studies and Monte Carlo over the random initial values, on Dask distributed.

``etdac sweep SWEEP.toml --out DIR``: :mod:`.spec` validates the file and
resolves every run (with its key), :mod:`.execute` runs them on a Dask
cluster, :mod:`.worker` is what a worker does with one run, :mod:`.store`
keeps the Parquet table, :mod:`.analysis` and :mod:`.report` turn it into
figures, a measured trade-off and a PDF.
"""

from .spec import RunSpec, Sweep, SweepError, load_sweep, run_key, sweep_from_dict

__all__ = ["RunSpec", "Sweep", "SweepError", "load_sweep", "run_key", "sweep_from_dict"]
