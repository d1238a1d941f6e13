"""``etdac identify``: rank candidate networks by the distance of their Table 2 from a target (the paper's).

:mod:`.graphs` enumerates connected labelled graphs, :mod:`.spec` reads an
identify file, :mod:`.distance` is the distance, :mod:`.table2` takes Table 2
from an event-log run, :mod:`.worker` runs one candidate on one seed,
:mod:`.search` does the successive halving on the sweep's Dask engine and
writes the ranking, :mod:`.report` draws it.
"""
