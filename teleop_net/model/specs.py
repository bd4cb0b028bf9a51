"""The ``name,k=v,...`` spec strings of controllers and operators (``--controller``,
``--operator``, sweep axes): split and checked against a registry, one line on bad input."""

from __future__ import annotations

from ..errors import InputError


def split_spec(spec: str, where: str, kind: str, tables: dict,
               known_extra: str = "") -> tuple[str, list[tuple[str, str]]]:
    """``name,k=v,...`` -> ``(name, [(k, v), ...])`` with ``v`` still text.

    ``tables`` maps each known name to its parameters (anything ``in`` works); an empty
    spec, an unknown name, a part without ``=`` or an unknown parameter raises
    :class:`InputError` (``where``; ``kind`` names the thing, ``known_extra`` is appended
    to the list of known names)."""
    parts = [p.strip() for p in str(spec).split(",") if p.strip()]
    if not parts:
        raise InputError(where, kind, "empty spec")
    name = parts[0]
    if name not in tables:
        raise InputError(where, name, f"unknown {kind} (known: {', '.join(tables)}{known_extra})")
    table = tables[name]
    pairs = []
    for p in parts[1:]:
        if "=" not in p:
            raise InputError(where, p, "expected k=v")
        k, v = (x.strip() for x in p.split("=", 1))
        if k not in table:
            raise InputError(where, k, f"unknown parameter of {name} (known: {', '.join(table)})")
        pairs.append((k, v))
    return name, pairs
