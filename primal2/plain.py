"""Config dataclasses as plain data, for the files that store them (checkpoints, dataset
manifests, scenario and results files) and for content hashes."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from omegaconf import OmegaConf


def plain(value: object) -> Any:
    """A config dataclass (or a mapping, list or value holding them) as JSON-able plain data:
    dicts, lists, numbers, strings, None; enums as their values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = OmegaConf.structured(value)
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=True, enum_to_str=True)
    return json.loads(json.dumps(value, default=_value))


def _value(v: Any) -> Any:
    if hasattr(v, "value"):  # an enum member
        return v.value
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return plain(v)
    raise TypeError(f"{type(v).__name__} is not plain data")


def from_plain(schema: type, data: dict | None) -> Any:
    """An instance of the config dataclass ``schema`` from plain ``data`` (missing keys take the
    schema's defaults; unknown keys and wrong types raise OmegaConf's errors, which name the key)."""
    merged = OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.create(data or {}))
    return OmegaConf.to_object(merged)
