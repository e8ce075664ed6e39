"""``vbeam batch``: the pipeline's steps as a Dask task graph (docs/cluster.md).

:mod:`vbcli.batch.graph` is the table of steps (the Makefile's rules as data) and the graphs built
from it, :mod:`vbcli.batch.steps` what a worker does with a step, :mod:`vbcli.batch.cluster` the
Dask side.  Only the last imports Dask, and only when a graph is run.
"""
