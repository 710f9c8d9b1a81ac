"""Layer 5, viz: figures of fields and particle tracks (matplotlib, headless).

Imports only from earlier layers (:mod:`granflow.exceptions`,
:mod:`granflow.core`, :mod:`granflow.plugin`, :mod:`granflow.numerics`,
:mod:`granflow.analysis`), never from workflows, the CLI or the accessor.
"""
