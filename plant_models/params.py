"""Parameter vectors shared by the models' numerics: defaults overridden by name, in the
order the generated code indexes them (p[0], p[1], ...)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def param_vector(defaults: Mapping[str, float], names: Sequence[str],
                 params: Mapping[str, float] | None, model: str) -> list[float]:
    """``defaults`` with ``params`` applied, as floats in ``names`` order; KeyError names
    any unknown parameter."""
    p = dict(defaults)
    if params:
        unknown = set(params) - set(p)
        if unknown:
            raise KeyError(f"unknown {model} parameters: {sorted(unknown)}")
        p.update(params)
    return [float(p[k]) for k in names]
