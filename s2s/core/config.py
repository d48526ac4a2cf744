"""Stage configuration: frozen, documented, validated dataclasses with TOML files and ``--set`` overrides.

Each stage declares one ``@dataclass(frozen=True)`` subclass of :class:`Config` whose fields are made with
:func:`option`, so every field carries its documentation and its bounds::

    @dataclass(frozen=True)
    class DistillConfig(Config):
        lr: float = option(3e-4, "AdamW learning rate.", gt=0)
        model: str = option("trans", "Model family.", choices=("bicycle", "ddm", "trans"))

Values are checked and coerced (int → float, list → tuple) at construction, and a bad value is reported
with the field's name and the value quoted. A resolved config is assembled by :func:`load_config` from
layers, later ones winning (documented in ``docs/config.md``):

    defaults  <  ``--config FILE.toml``  <  ``--set key=value`` (repeatable, dotted keys)  <  dedicated flags

The resolved config is stored in every artifact (:meth:`Config.to_dict`) and printed as commented TOML by
``--print-config`` (:func:`to_toml`), which can be fed back with ``--config``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, get_args, get_origin

from s2s.core.errors import ConfigError, S2SError

C = TypeVar("C", bound="Config")
INT_LIMIT = 2**63 - 1  # what SQLite, torch seeds and int64 tensors hold
NO_TIME_LIMIT = 0.0  # a stage's max_minutes (train, distill): no wall-clock limit, its budget alone decides
_MISSING = dataclasses.MISSING


def option(
    default: Any = _MISSING,
    doc: str = "",
    *,
    default_factory: Any = _MISSING,
    choices: tuple[Any, ...] | None = None,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    former: Any = _MISSING,
) -> Any:
    """A documented config field; bounds and choices are checked when the config is constructed. ``former``:
    for a field added to a stage that had run without it, the value that does what the stage did before; at
    that value :meth:`Config.key_dict` leaves the field out, so a step keyed before it existed is still found."""
    if not doc:
        raise ValueError("every config field needs a doc string")
    meta = {"doc": doc, "choices": choices, "gt": gt, "ge": ge, "lt": lt, "le": le}
    if former is not _MISSING:
        meta["former"] = former
    if default_factory is not _MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Config:
    """Base class of stage configs. Subclasses override :meth:`validate` for checks across fields."""

    # Fields that say where or how wide a run executes, not what it makes: a pipeline's step key leaves them
    # out (s2s reproduce), so the same step on another device or with more workers is the same step. A stage
    # whose output does depend on such a field (collect's slices are seeded per worker) does not list it.
    RUN_ONLY: ClassVar[tuple[str, ...]] = ("device", "threads")

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in fields(self):
            name = f"{type(self).__name__}.{f.name}"
            value, hint = getattr(self, f.name), hints[f.name]
            if _is_config_type(hint) and isinstance(value, dict):  # a partial table: over the field's default
                value = dataclasses.replace(_default(f), **_build_nested(hint, _coerce_table(hint, value, name, "")))
            value = _coerce(value, hint, name)
            _check_bounds(value, f.metadata, name)
            object.__setattr__(self, f.name, value)
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; raise :class:`ConfigError` quoting the offending values."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML-ready dict (tuples become lists, nested configs become dicts)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}

    def key_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` without the fields at their ``former`` value (:func:`option`), nested configs alike:
        what identifies a recipe across code versions (``s2s reproduce``'s step keys)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if "former" in f.metadata and _plain(value) == _plain(f.metadata["former"]):
                continue
            out[f.name] = value.key_dict() if isinstance(value, Config) else _plain(value)
        return out

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any], source: str = "config") -> C:
        """Build from a (possibly partial, possibly nested) dict; unknown keys are refused by name."""
        return cls(**_build_nested(cls, _coerce_table(cls, data, source, prefix="")))

    def replace(self: C, **changes: Any) -> C:
        return dataclasses.replace(self, **changes)

    def check_with(self, **checks: Callable[[Any], object]) -> None:
        """Validate fields with checks defined elsewhere (device strings, artifact names, …): the first that
        raises an :class:`S2SError` or ``ValueError`` becomes a ConfigError naming the field and its value."""
        for name, check in checks.items():
            value = getattr(self, name)
            try:
                check(value)
            except (S2SError, ValueError) as err:
                raise ConfigError(f"{type(self).__name__}.{name} = {_short(value)}: {err}") from None


def load_config(
    cls: type[C],
    *,
    file: Path | None = None,
    sets: typing.Sequence[str] = (),
    flags: dict[str, Any] | None = None,
) -> C:
    """Resolve a config from its layers: defaults < TOML ``file`` < ``--set`` overrides < ``flags``.

    ``flags`` holds the values of dedicated CLI options (``--seed``, ``--model`` …); ``None`` means "not given".
    """
    merged: dict[str, Any] = {}
    if file is not None:
        _merge(merged, _coerce_table(cls, read_toml(file), str(file), prefix=""))
    for item in sets:
        _merge(merged, _coerce_table(cls, parse_set(item), f"--set {_clip(item)}", prefix=""))
    given = {k: v for k, v in (flags or {}).items() if v is not None}
    _merge(merged, _coerce_table(cls, given, "command-line option", prefix=""))
    return cls(**_build_nested(cls, merged))


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML config file, reporting a missing file or a syntax error in one line."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {path}: not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"config file {path}: cannot be read ({err})") from None
    except (tomllib.TOMLDecodeError, ValueError) as err:
        raise ConfigError(f"config file {path}: invalid TOML ({err})") from None
    except RecursionError:
        raise ConfigError(f"config file {path}: nested too deeply") from None


def parse_set(item: str) -> dict[str, Any]:
    """``"a.b=1e-3"`` → ``{"a": {"b": 0.001}}``. The value is read as TOML, else kept as a bare string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part.strip() for part in key.split(".")):
        raise ConfigError(f"--set {item!r}: expected key=value (dotted keys for nested fields)")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):  # ValueError: an integer of 4,300+ digits
        value = raw
    nested: dict[str, Any] = {}
    cursor = nested
    *parents, leaf = [part.strip() for part in key.split(".")]
    for part in parents:
        cursor = cursor.setdefault(part, {})
    cursor[leaf] = value
    return nested


def to_toml(config: Config) -> str:
    """Commented TOML of a config: each field's doc above its value; loadable with ``--config``."""
    lines = [f"# {type(config).__name__}"]
    _emit_table(config, lines, prefix="")
    return "\n".join(lines) + "\n"


def describe(cls: type[Config]) -> list[dict[str, Any]]:
    """Key, type, default and doc of every field, nested configs flattened with dotted keys."""
    rows: list[dict[str, Any]] = []
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        default = _default(f)
        if isinstance(default, Config):
            rows += [{**r, "key": f"{f.name}.{r['key']}"} for r in describe(type(default))]
        else:
            rows.append({"key": f.name, "type": _type_name(hints[f.name]), "default": _plain(default),
                         "doc": f.metadata.get("doc", "")})
    return rows


# --- coercion -----------------------------------------------------------------------------------------


def _coerce_table(cls: type[Config], data: dict[str, Any], source: str, prefix: str) -> dict[str, Any]:
    """Check the keys of one layer against ``cls`` and coerce its values; nested tables recurse."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'config'} must be a table, got {data!r}")
    known = {f.name: f for f in fields(cls)}
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}' for {cls.__name__}; valid keys: {', '.join(known)}"
            )
        hint = hints[key]
        if _is_config_type(hint):
            out[key] = _coerce_table(hint, value, source, prefix=f"{prefix}{key}.")
        else:
            out[key] = _coerce(value, hint, f"{source}: {prefix}{key}")
    return out


def _build_nested(cls: type[Config], merged: dict[str, Any]) -> dict[str, Any]:
    """Turn nested dicts of merged layers into nested configs, each over its field's default instance."""
    hints = typing.get_type_hints(cls)
    out = dict(merged)
    for f in fields(cls):
        hint = hints[f.name]
        if _is_config_type(hint) and isinstance(out.get(f.name), dict):
            try:
                out[f.name] = dataclasses.replace(_default(f), **_build_nested(hint, out[f.name]))
            except ConfigError as err:  # name the field as the user wrote it: TrainConfig.ppo.lr
                raise ConfigError(_renamed(str(err), f"{hint.__name__}.", f"{cls.__name__}.{f.name}.")) from None
    return out


def _renamed(message: str, old: str, new: str) -> str:
    return new + message[len(old):] if message.startswith(old) else message


def _default(f: dataclasses.Field) -> Any:
    return f.default if f.default is not _MISSING else f.default_factory()  # type: ignore[misc]


def _coerce(value: Any, hint: Any, name: str) -> Any:
    """Return ``value`` as type ``hint`` or raise a ConfigError naming ``name`` and quoting the value."""
    origin, args = get_origin(hint), get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        if isinstance(value, str) and value.lower() == "none" and type(None) in args:  # TOML has no null
            return None
        for arm in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arm, name)
            except ConfigError:
                continue
        raise ConfigError(f"{name} = {_short(value)}: expected {_type_name(hint)}")
    if origin is Literal:
        if not any(value == a and type(value) is type(a) for a in args):  # 1.0 and True are not 1
            raise ConfigError(f"{name} = {_short(value)}: must be one of {', '.join(map(repr, args))}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} = {_short(value)}: expected a list")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(f"{name} = {_short(value)}: expected {len(args)} items")
            items = [_coerce(v, a, f"{name}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            arm = args[0] if args else Any
            items = [_coerce(v, arm, f"{name}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if _is_config_type(hint):
        if isinstance(value, hint):
            return value
        if isinstance(value, dict):
            return hint.from_dict(value, source=name)
        raise ConfigError(f"{name} = {_short(value)}: expected a table of {hint.__name__}")
    return _coerce_scalar(value, hint, name)


def _coerce_scalar(value: Any, hint: Any, name: str) -> Any:
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if abs(value) > INT_LIMIT:
                raise ConfigError(f"{name} = {_short(value)}: out of range (at most {INT_LIMIT} in magnitude)")
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return _finite(value, name)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
    elif isinstance(hint, type) and isinstance(value, hint):
        return value
    else:
        raise TypeError(f"config field {name} has an unsupported type {hint!r}")
    raise ConfigError(f"{name} = {_short(value)}: expected {_type_name(hint)}")


def _finite(value: float, name: str) -> float:
    """A float field's value; infinities and NaN are refused (no field means them, and one would train
    on NaN losses or publish non-strict JSON)."""
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError(f"{name} = {_short(value)}: must be a finite number")
    return number


def _short(value: Any) -> str:
    """``repr(value)``, clipped: an error line quotes the value, not 100,000 digits of it."""
    return _clip(repr(value))


def _clip(text: str) -> str:
    return text if len(text) <= 40 else f"{text[:20]}…({len(text)} characters)"


def _check_bounds(value: Any, meta: typing.Mapping[str, Any], name: str) -> None:
    if value is None:
        return
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{name} = {_short(value)}: must be one of {', '.join(map(repr, choices))}")
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(f"{name} = {_short(value)}: must be a number, not NaN")
    for key, ok, word in (
        ("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
        ("lt", lambda v, b: v < b, "<"), ("le", lambda v, b: v <= b, "<="),
    ):
        bound = meta.get(key)
        if bound is not None and not ok(value, bound):
            raise ConfigError(f"{name} = {_short(value)}: must be {word} {bound}")


def _is_config_type(hint: Any) -> bool:
    return isinstance(hint, type) and issubclass(hint, Config)


def _type_name(hint: Any) -> str:
    if get_origin(hint) is Literal:
        return " | ".join(map(repr, get_args(hint)))
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _plain(value: Any) -> Any:
    if isinstance(value, Config):
        return value.to_dict()
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _merge(into: dict[str, Any], layer: dict[str, Any]) -> None:
    for key, value in layer.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


# --- TOML emission ------------------------------------------------------------------------------------


def _emit_table(config: Config, lines: list[str], prefix: str) -> None:
    nested: list[tuple[str, Config]] = []
    for f in fields(config):
        value = getattr(config, f.name)
        if isinstance(value, Config):
            nested.append((f.name, value))
            continue
        lines.append(f"# {f.metadata.get('doc', '')}")
        if value is None:
            lines.append(f'{f.name} = "none"')
        else:
            lines.append(f"{f.name} = {_toml_value(_plain(value))}")
    for name, sub in nested:
        lines.append("")
        lines.append(f"[{prefix}{name}]")
        _emit_table(sub, lines, prefix=f"{prefix}{name}.")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")
