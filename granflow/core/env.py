"""The ``GRANFLOW_*`` environment flags, read in one place.

========================================  ===========================================
``GRANFLOW_STRICT_PLUGINS=1``              plugin load and registration failures raise
``GRANFLOW_DISABLE_PLUGIN_AUTOLOAD=1``     entry points are not loaded (built-ins only)
``GRANFLOW_BLOCK_PLUGINS=a,b``             these plugins are not loaded
========================================  ===========================================

A flag is true when its value is ``1``, ``true``, ``yes`` or ``on`` (any case,
surrounding spaces ignored); unset or anything else is false.
"""

from __future__ import annotations

import os

__all__ = ["TRUE_VALUES", "env_flag", "env_list"]

#: Values (lower case, stripped) that make a flag true.
TRUE_VALUES = frozenset({"1", "true", "yes", "on"})


def env_flag(name: str) -> bool:
    """Whether the environment variable ``name`` is set to a true value.

    Examples
    --------
    >>> import os
    >>> os.environ["GRANFLOW_EXAMPLE_FLAG"] = " Yes "
    >>> env_flag("GRANFLOW_EXAMPLE_FLAG"), env_flag("GRANFLOW_UNSET_FLAG")
    (True, False)
    """
    return os.environ.get(name, "").strip().lower() in TRUE_VALUES


def env_list(name: str) -> list[str]:
    """The comma-separated items of ``name`` (stripped, empty items dropped)."""
    return [item.strip() for item in os.environ.get(name, "").split(",") if item.strip()]
