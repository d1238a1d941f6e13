"""``etdac table1``: the paper's Table 1 properties measured per triggering mechanism (see docs/table1.md).

:mod:`.plan` resolves the runs (every mechanism on every seed to ``t_final``,
and the initialization Monte Carlo on a shorter horizon), :mod:`.worker` is
what a Dask worker does with one run (simulate, window evidence, the limit
rules), :mod:`.judge` turns the rows and the locality analysis into the four
verdicts and the measured columns, :mod:`.command` runs it all on the sweep's
Dask engine and writes ``table1.json``, :mod:`.report` draws ``table1.pdf``.
"""
