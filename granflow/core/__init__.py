"""Layer 1, core: the data model every other layer builds on.

Geometry, scene and presets, schema and validation, dataset constructors,
provenance, closures, netCDF io, env flags and progress. Imports only from
:mod:`granflow.exceptions` (layer 0), never from a later layer.
"""
