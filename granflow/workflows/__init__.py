"""Layer 6, workflows: the paper study, ensembles and sweeps, the benchmarks runner.

Imports only from earlier layers (:mod:`granflow.exceptions` through
:mod:`granflow.viz`), never from the CLI or the accessor.
"""
