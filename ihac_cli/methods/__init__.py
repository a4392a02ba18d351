"""Methods as plug-ins: one file per method (family) in this package declares everything
about it — name, report label, switches, config defaults, when the teacher is asked, the loss
terms it adds, its LLM mode and the methods it is reported beside. The trainer, the PPO
update, sweeps, results and the report read this registry; no method name is spelled
anywhere else in the package (tests/test_methods_registry.py checks).
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import Method, Switches, registry

__all__ = ["Method", "Switches", "get_method", "method_names", "registry", "proposed", "variant_names",
           "switches_of", "label_of", "default_method"]

_loaded = False


def _load_all() -> None:
    """Import every module of this package once: defining a Method subclass registers it."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if not info.name.startswith("_") and info.name != "base":
            importlib.import_module(f"{__name__}.{info.name}")


def method_names() -> tuple[str, ...]:
    """Every registered method, in table order."""
    return tuple(sorted(registry(), key=lambda n: (registry()[n].order, n)))


def get_method(name: str) -> Method:
    from ..errors import UserError

    try:
        return registry()[name]
    except KeyError:
        raise UserError(f"unknown method {name!r}; valid methods: {', '.join(method_names())}") from None


def default_method() -> Method:
    """What ``--method`` is when not given (PPO alone)."""
    return next(m for m in registry().values() if m.default)


def proposed() -> Method:
    """The method the paper proposes (the ablation and sensitivity studies vary it)."""
    return next(m for m in registry().values() if m.proposed)


def variant_names() -> tuple[str, ...]:
    """The ablation variants (of the proposed method), in the paper's order."""
    return tuple(proposed().variants)


def switches_of(config: dict) -> Switches | None:
    """A run record's switches (its variant's, else its method's; None for an unknown one)."""
    method = registry().get(config.get("method") or "")
    if method is None:
        return None
    return method.variants.get(config.get("variant") or "") or method.switches


def label_of(name: str) -> str:
    """A method's label in tables (an unknown name as it is)."""
    method = registry().get(name)
    return method.label if method is not None else name
