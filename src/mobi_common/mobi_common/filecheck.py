"""Reading and validating the project's YAML files (worlds, plans): every error names the file,
the key path and the reason. Pure (yaml, numpy only)."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Type

import numpy as np
import yaml

__all__ = ["read_yaml", "KeyChecker"]


def read_yaml(path: str | os.PathLike, error: Type[Exception]) -> Any:
    """The parsed YAML of ``path``; ``error("<path>: cannot read: ...")`` or ``"not valid YAML"``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise error(f"{p}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise error(f"{p}: offset {e.start}: not UTF-8 text ({e.reason})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise error(f"{p}: not valid YAML: {e}") from None


class KeyChecker:
    """Typed reads of a parsed mapping; a bad value raises ``error("<source>: <key>: <reason>")``."""

    error: Type[Exception] = ValueError

    def __init__(self, source: str, error: Type[Exception] | None = None):
        self.source = source
        if error is not None:
            self.error = error

    def fail(self, key: str, reason: str):
        raise self.error(f"{self.source}: {key}: {reason}")

    def mapping(self, v, key) -> dict:
        if not isinstance(v, dict):
            self.fail(key, f"must be a mapping, got {type(v).__name__}")
        return v

    def seq(self, v, key) -> list:
        if not isinstance(v, list):
            self.fail(key, f"must be a list, got {type(v).__name__}")
        return v

    def number(self, v, key, positive=False, nonneg=False) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, f"must be a finite number, got {v!r}")
        if positive and not v > 0:
            self.fail(key, f"must be positive, got {v!r}")
        if nonneg and v < 0:
            self.fail(key, f"must not be negative, got {v!r}")
        return float(v)

    def integer(self, v, key, minimum=None) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"must be an integer, got {v!r}")
        if minimum is not None and v < minimum:
            self.fail(key, f"must be at least {minimum}, got {v!r}")
        return int(v)

    def string(self, v, key) -> str:
        if not isinstance(v, str) or not v.strip():
            self.fail(key, f"must be a non-empty string, got {v!r}")
        return v

    def point(self, v, key) -> np.ndarray:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            self.fail(key, f"must be a point [x, y], got {v!r}")
        return np.array([self.number(v[0], key + "[0]"), self.number(v[1], key + "[1]")])

    def vector(self, v, key, n) -> tuple:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            self.fail(key, f"must be a list of {n} numbers, got {v!r}")
        return tuple(self.number(x, f"{key}[{k}]") for k, x in enumerate(v))

    def choice(self, v, key, options) -> str:
        if v not in options:
            self.fail(key, f"must be one of {', '.join(options)}, got {v!r}")
        return v

    def keys(self, d: dict, key: str, required: set, optional: set):
        for k in sorted(required):
            if k not in d:
                self.fail(f"{key}.{k}" if key else k, "missing")
        for k in d:
            if k not in required and k not in optional:
                allowed = ", ".join(sorted(required | optional))
                self.fail(f"{key}.{k}" if key else str(k), f"unknown key (allowed: {allowed})")
