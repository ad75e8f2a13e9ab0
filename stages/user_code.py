"""Naming user-supplied objects: a registry key, or ``module:attribute``."""

from __future__ import annotations

import importlib
from collections.abc import Iterable

from stages.errors import ParameterError


def import_attribute(spec: str, key: str, known: Iterable[str]) -> object:
    """Import ``spec`` written as ``module:attribute``; errors name the parameter ``key``.

    The attribute is whatever the module holds: the caller checks what it is.

    ``known`` lists the registry names, quoted in the error when ``spec`` is neither.
    """
    if ":" not in spec:
        raise ParameterError(key, repr(spec), f"one of {sorted(known)} or 'module:attribute'")
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ParameterError(key, repr(spec), f"an importable module ({exc})") from None
    except Exception as exc:  # the module itself fails (SyntaxError, ZeroDivisionError, ...): the user's to fix
        raise ParameterError(
            key, repr(spec), f"a module that imports; importing {module_name!r} raised {type(exc).__name__}: {exc}"
        ) from None
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise ParameterError(key, repr(spec), f"an attribute {attribute!r} of module {module_name!r}") from None
