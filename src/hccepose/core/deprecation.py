"""Old public names kept for one release: each warns (DeprecationWarning, pointing at its caller) and calls its
replacement, so code written against the old name keeps working while it moves."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any


def deprecated_alias(new: Callable[..., Any], old_name: str) -> Callable[..., Any]:
    """A function named ``old_name`` that warns that it is deprecated (naming ``new``) and returns
    ``new(*args, **kwargs)``."""

    @functools.wraps(new)
    def alias(*args: Any, **kwargs: Any) -> Any:
        warnings.warn(f"{old_name} is deprecated and will be removed; use {new.__name__}", DeprecationWarning,
                      stacklevel=2)
        return new(*args, **kwargs)

    alias.__name__ = alias.__qualname__ = old_name
    alias.__doc__ = f"Deprecated: the old name of :func:`{new.__name__}` (warns, then calls it)."
    return alias
