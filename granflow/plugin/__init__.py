"""Layer 2, plugin: the plugin host through which model backends are found and run.

Hook specs, the model and metric registries, the pluggy manager,
:class:`~granflow.plugin.backend.ModelBackend` and ``ParameterSpec``,
``solve``/``models`` and the planner. Imports only from earlier layers
(:mod:`granflow.exceptions`, :mod:`granflow.core`).
"""
