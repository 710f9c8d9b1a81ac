"""Model-agnostic numerics shared by the PDE backends (private).

``grid``
    the mapped-coordinate channel (:class:`~granflow._numerics.grid.Geometry`),
    the graded grid in ``eta = x / Lz(z)`` and the growing z-step sequence
    landing on the requested heights and the hopper kink (NumPy);
``ppoly``
    evaluation of piecewise cubics (NumPy);
``_kernels``
    numba kernels (Thomas tridiagonal solves, the step builder, derivative
    weights, monotone Hermite output).  Imported only inside functions, so
    ``import granflow`` never imports numba.
"""
