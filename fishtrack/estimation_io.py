"""Reading and writing fitted fusion parameters (backend-neutral: json + dataclasses only).

``fishtrack fit-fusion DIVE --out params.json`` writes the fitted ``FusionConfig`` with
``save_fusion_params``; ``fishtrack run`` reads it back with ``load_fusion_params``.

File format (JSON object):
    {"format": "fishtrack-fusion-params", "version": 1,
     "config": {<every FusionConfig field>: value, ...},
     "fit": {<diagnostics: nll, nll_init, steps, converged, rows, ...>}}
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

from fishtrack.core.config import FusionConfig

__all__ = ["save_fusion_params", "load_fusion_params", "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "fishtrack-fusion-params"
FORMAT_VERSION = 1


def save_fusion_params(path: str | os.PathLike, config: FusionConfig, diagnostics: dict | None = None) -> str:
    """Write ``config`` (and optional fit diagnostics) to a JSON file; returns the path.

    Raises:
        TypeError: if ``config`` is not a ``FusionConfig``.
    """
    if not isinstance(config, FusionConfig):
        raise TypeError(f"save_fusion_params: config must be a FusionConfig, got {type(config).__name__}")
    diag = _json_safe(dict(diagnostics or {}))
    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "config": dataclasses.asdict(config), "fit": diag}
    path = os.fspath(path)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=2, sort_keys=True)
        fh.write("\n")
    os.replace(tmp, path)
    return path


def _json_safe(v):
    # JSON has no NaN / inf: write null (nested dicts and lists too, e.g. standard errors)
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def load_fusion_params(path: str | os.PathLike) -> FusionConfig:
    """Read a file written by ``save_fusion_params`` back into a ``FusionConfig``.

    Unknown keys are rejected (a typo would otherwise be silently ignored); missing keys take
    the defaults. Values of a hand-edited file are coerced to each field's type: numbers given
    as strings ("2.5"), booleans as true/false/yes/no/on/off/1/0, an optional number as null
    or "none" (``FusionConfig.from_dict``).

    Raises:
        ValueError: if the file is not valid JSON of this format, names unknown fields, or holds
            values that cannot be coerced or that ``FusionConfig`` rejects. The message names the
            file and the field.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid UTF-8 JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise ValueError(f"{path}: not a fishtrack fusion-parameter file (format {FORMAT_NAME!r} expected)")
    if doc.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported version {doc.get('version')!r} (expected {FORMAT_VERSION})")
    cfg = doc.get("config")
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: 'config' must be an object")
    # from_dict coerces hand-edited strings ("2.5", "true", "none") and names file and field
    return FusionConfig.from_dict(cfg, source=path)
