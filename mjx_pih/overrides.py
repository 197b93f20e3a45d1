"""``FIELD=VALUE`` overrides of the config dataclasses, each value parsed by its field's type.

The one parser behind every CLI's ``--set`` / ``--env-set``: ``apply(config, ["kl_weight=0.01",
"hidden=256,256", "camera.pixel_noise_px=1"])`` returns a new config; a nested dataclass field
is reached with a dot. Unknown fields and unparsable values raise ``ValueError`` naming them.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from typing import Any

TRUE, FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


def parse(items: list[str]) -> dict[str, str]:
    """["a=1", "b.c=x"] → {"a": "1", "b.c": "x"}; a malformed or repeated item raises."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"an override is FIELD=VALUE, got {item!r}")
        if name in out:
            raise ValueError(f"{name} is set twice")
        out[name] = value.strip()
    return out


def _cast(name: str, text: str, like: Any):
    """``text`` as a value of ``like``'s type (the field's current value)."""
    if isinstance(like, bool):
        low = text.lower()
        if low in TRUE or low in FALSE:
            return low in TRUE
        raise ValueError(f"{name} takes true or false, got {text!r}")
    if isinstance(like, tuple):
        parts = [p for p in text.replace(":", ",").split(",") if p.strip()]
        element = like[0] if like else ""
        return tuple(_cast(name, p.strip(), element) for p in parts)
    if like is None:  # an optional field left unset: a number or none
        if text.lower() == "none":
            return None
        try:
            return float(text) if any(c in text for c in ".eE") else int(text)
        except ValueError:
            return text
    for kind in (int, float):
        if isinstance(like, kind):
            try:
                return kind(text) if kind is float else int(text)
            except ValueError:
                raise ValueError(f"{name} takes {kind.__name__}, got {text!r}") from None
    return text


def _fixed_length(cls, name: str) -> int | None:
    """The number of values of a ``tuple[X, X]``-annotated field (None: any or not a tuple)."""
    hint = typing.get_type_hints(cls).get(name)
    args = typing.get_args(hint)
    if typing.get_origin(hint) is not tuple or not args or Ellipsis in args:
        return None
    return len(args)


def apply(config, items: list[str] | dict[str, str]):
    """``config`` with the overrides applied (a dataclass; nested ones through dots)."""
    overrides = parse(items) if isinstance(items, list) else dict(items)
    nested: dict[str, dict[str, str]] = {}
    flat: dict[str, Any] = {}
    names = [f.name for f in dataclasses.fields(config)]
    for name, text in overrides.items():
        head, _, rest = name.partition(".")
        if head not in names:
            close = difflib.get_close_matches(head, names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"unknown {type(config).__name__} field {head!r}{hint}")
        value = getattr(config, head)
        if rest:
            if not dataclasses.is_dataclass(value):
                raise ValueError(f"{head} has no fields; set it as {head}=VALUE")
            nested.setdefault(head, {})[rest] = text
        elif dataclasses.is_dataclass(value):
            raise ValueError(f"{head} is a group of fields; set one as {head}.FIELD=VALUE")
        else:
            flat[head] = _cast(name, text, value)
            size = _fixed_length(type(config), head)
            if size is not None and len(flat[head]) != size:
                raise ValueError(f"{name} takes {size} values, got {len(flat[head])} "
                                 f"({text!r})")
    for head, sub in nested.items():
        flat[head] = apply(getattr(config, head), sub)
    return dataclasses.replace(config, **flat)  # the dataclass validates the result


def changed(base, config) -> dict[str, Any]:
    """The fields of ``config`` that differ from ``base`` (dotted for nested dataclasses)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(base):
        a, b = getattr(base, f.name), getattr(config, f.name)
        if dataclasses.is_dataclass(a):
            out.update({f"{f.name}.{k}": v for k, v in changed(a, b).items()})
        elif a != b:
            out[f.name] = b
    return out
