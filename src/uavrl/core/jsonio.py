"""Strict JSON for everything a user reads: reports, ``--json`` output, ``bench --out``.

Python's ``json`` writes NaN and infinity as the bare words ``NaN`` and ``Infinity``, which
are not JSON: ``jq``, browsers' ``JSON.parse`` and most other readers refuse the whole file.
:func:`json_text` writes such a number as ``null`` (a metric that has no value, such as the
mean time to target of a method that never reached it) and never emits a bare word.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


def finite_or_none(value: Any) -> Any:
    """``value`` with every NaN or +/-inf float (in nested dicts, lists and tuples) replaced
    by ``None``; tuples become lists, as JSON has no tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    return value


def json_text(payload: Any, indent: int | None = None) -> str:
    """``payload`` as strict JSON text: NaN and +/-inf become ``null`` (``allow_nan=False``
    guards the rest; a value JSON cannot hold at all is a ``TypeError``)."""
    return json.dumps(finite_or_none(payload), indent=indent, allow_nan=False)


def write_json(path: str | Path, payload: Any, indent: int | None = 2) -> Path:
    """Write ``payload`` to ``path`` as strict JSON (:func:`json_text`) with a final newline;
    returns the path."""
    path = Path(path)
    path.write_text(json_text(payload, indent=indent) + "\n", encoding="utf-8")
    return path
