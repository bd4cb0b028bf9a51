"""What the commands print: ``--json`` objects as strict JSON (docs/metrics.md)."""

from __future__ import annotations

import json
import sys


def finite(obj):
    """NaN/inf -> null, so the output is strict JSON (docs/metrics.md: null = undefined)."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    return obj


def print_json(obj) -> None:
    """Write ``obj`` to stdout as one line of strict JSON (numpy values converted)."""
    from ..observe.recording import json_default
    obj = json.loads(json.dumps(obj, default=json_default))
    sys.stdout.write(json.dumps(finite(obj), allow_nan=False) + "\n")
