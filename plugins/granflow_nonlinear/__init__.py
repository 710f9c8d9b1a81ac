"""Built-in granflow plugin `nonlinear` (registered through the `granflow` entry-point group).

Its backend is not implemented yet (see the project's issues); the plugin
is wired up, packaged and loaded like any other, and registers no model.
"""
