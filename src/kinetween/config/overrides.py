"""``--set section.key=value`` overrides: each value parsed against the type of the field it replaces, so a bad key
or value is a ConfigError naming it."""

from __future__ import annotations

import dataclasses
import json

from kinetween.config.run import Config
from kinetween.errors import ConfigError


def _convert(text: str, current, key: str):
    try:
        if key.split(".")[-1] == "bf16" and text.lower() == "auto":
            return "auto"
        if isinstance(current, bool) or key.split(".")[-1] == "bf16":
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, dict):
            value = json.loads(text)
            if not isinstance(value, dict):
                raise ValueError
            return value
        return text
    except ValueError:
        kind = type(current).__name__
        raise ConfigError(f"override {key}={text}: expected a {kind}", param="override") from None


def apply_overrides(cfg: Config, overrides: list[str]) -> Config:
    """``["model.d_model=128", "train.losses.l_c=2"]`` -> a new Config; ConfigError names a bad key or value."""
    for item in overrides or []:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: expected section.key=value", param="override")
        cfg = _replace_path(cfg, key.strip().split("."), text.strip(), key)
    return cfg


def _replace_path(obj, path, text, full_key):
    names = {f.name for f in dataclasses.fields(obj)}
    if path[0] not in names:
        raise ConfigError(f"override {full_key}: unknown key {path[0]!r}; expected one of {', '.join(sorted(names))}", param="override")
    current = getattr(obj, path[0])
    if len(path) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} is a section; name a key inside it", param="override")
        value = _convert(text, current, full_key)
    else:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"override {full_key}: {path[0]!r} has no keys", param="override")
        value = _replace_path(current, path[1:], text, full_key)
    return dataclasses.replace(obj, **{path[0]: value})
