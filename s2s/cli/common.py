"""What every command shares: global state, the stage options, and output in human or JSON form."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Optional, TypeVar

import typer
from rich.console import Console

from s2s.core import strict_json
from s2s.core.config import Config, load_config, to_toml
from s2s.core.errors import ConfigError, S2SError
from s2s.core.registry import Registry

C = TypeVar("C", bound=Config)

DEFAULT_REGISTRY = "registry"


@dataclass
class AppState:
    """Global options, set by the top-level callback and refined by each command's own options."""

    registry_path: str = DEFAULT_REGISTRY  # kept a string: Path("") would silently mean the current folder
    json: bool = False
    seed: int | None = None
    device: str | None = None
    config: Path | None = None
    sets: list[str] = field(default_factory=list)
    print_config: bool = False

    def registry(self) -> Registry:
        return Registry(self.registry_path)


def state(ctx: typer.Context, json_flag: bool = False) -> AppState:
    app_state = ctx.find_root().obj
    if not isinstance(app_state, AppState):  # a sub-app invoked on its own (tests)
        app_state = AppState()
        ctx.find_root().obj = app_state
    app_state.json = app_state.json or json_flag
    return app_state


# Options every stage command accepts (also accepted before the command, as global options).
JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")]
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML file with the stage's config.")]
SetOpt = Annotated[Optional[list[str]], typer.Option(
    "--set", help="Override one config key: key=value (repeatable, dotted keys).")]
PrintConfigOpt = Annotated[bool, typer.Option("--print-config", help="Print the resolved config as TOML and exit.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed for every random number generator.")]
DeviceOpt = Annotated[Optional[str], typer.Option("--device", help="auto, cpu, cuda, cuda:N.")]


@dataclass(frozen=True)
class StageOptions:
    """The options every stage command shares, as one value (see :func:`stage_command`)."""

    config: Path | None = None
    sets: list[str] | None = None
    print_config: bool = False
    seed: int | None = None
    device: str | None = None
    json: bool = False


# parameter name → (its typer annotation, default, the StageOptions field it fills)
_SHARED = {
    "config": (ConfigOpt, None, "config"), "sets": (SetOpt, None, "sets"),
    "print_config_flag": (PrintConfigOpt, False, "print_config"), "seed": (SeedOpt, None, "seed"),
    "device": (DeviceOpt, None, "device"), "json_flag": (JsonOpt, False, "json"),
}


def stage_command(*, seed: bool = True, device: bool = True) -> Callable[[Callable], Callable]:
    """Give a command the shared stage options, defined once here: the command declares its own options
    and a last parameter ``options: StageOptions``, and receives them in it. ``seed=False`` /
    ``device=False`` leave out an option the command cannot use (it is then an unknown option, not ignored)."""
    names = [n for n in _SHARED if (n != "seed" or seed) and (n != "device" or device)]

    def wrap(fn: Callable) -> Callable:
        own = [p for p in inspect.signature(fn, eval_str=True).parameters.values() if p.name != "options"]
        shared = [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=_SHARED[n][1], annotation=_SHARED[n][0])
                  for n in names]

        @functools.wraps(fn)
        def command(*args: Any, **kwargs: Any) -> Any:
            options = StageOptions(**{_SHARED[n][2]: kwargs.pop(n, _SHARED[n][1]) for n in names})
            return fn(*args, options=options, **kwargs)

        command.__signature__ = inspect.Signature([*own, *shared])  # type: ignore[attr-defined]
        command.__annotations__ = {k: v for k, v in fn.__annotations__.items() if k != "options"} \
            | {n: _SHARED[n][0] for n in names}
        return command
    return wrap


def stage_state(ctx: typer.Context, options: StageOptions) -> AppState:
    """Merge a stage command's options over the global ones (the command's win)."""
    s = state(ctx, options.json)
    s.config = options.config or s.config
    s.sets = [*s.sets, *(options.sets or [])]
    s.print_config = s.print_config or options.print_config
    s.seed = options.seed if options.seed is not None else s.seed
    s.device = options.device or s.device
    return s


def resolve_config(s: AppState, cls: type[C], flags: dict[str, Any]) -> C:
    """The stage config: defaults < --config < --set < flags (``--seed``/``--device`` included)."""
    names = {f.name for f in dataclasses.fields(cls)}
    given = {k: v for k, v in (("seed", s.seed), ("device", s.device)) if v is not None}
    ignored = sorted(set(given) - names)
    if ignored:  # a flag the stage has no use for is an error, not silently dropped
        raise ConfigError(f"--{ignored[0]} {given[ignored[0]]}: this command takes no --{ignored[0]} "
                          f"({cls.__name__} has no {ignored[0]}; it runs on the CPU)" if ignored[0] == "device"
                          else f"--{ignored[0]}: this command takes no --{ignored[0]}")
    return load_config(cls, file=s.config, sets=s.sets, flags={**given, **flags})


def print_config(s: AppState, config: Config) -> None:
    if s.json:
        emit_json(config.to_dict())
    else:
        sys.stdout.write(to_toml(config))


def png_out(path: Path) -> Path:
    """Where a drawing asked for with ``--out PATH`` goes: PATH, with ``.png`` added when it has no suffix;
    refused (one line) when it names a folder or its folder does not exist, before any work is done."""
    target = path if path.suffix else path.with_name(path.name + ".png")
    if path.is_dir() or target.is_dir():
        raise S2SError(f"--out {path}: is a folder; name the PNG file to write")
    if not target.parent.is_dir():
        raise S2SError(f"--out {path}: folder {target.parent} does not exist")
    if target.suffix.lower() != ".png":
        raise S2SError(f"--out {path}: a drawing is written as PNG; name a .png file")
    return target


class _PlainConsole(Console):
    """Prints what it is given as it is: no markup parsing (a stored path like ``[/bold]`` is text) and no
    terminal control characters (an ESC sequence in someone's manifest or track name is shown, not run)."""

    def print(self, *objects: Any, **kwargs: Any) -> None:
        super().print(*(printable(o) if isinstance(o, str) else o for o in objects), **kwargs)


def printable(text: str) -> str:
    """``text`` with control characters other than newline and tab shown as ``\\xNN`` escapes."""
    return "".join(ch if ch in "\n\t" or not (ord(ch) < 32 or 127 <= ord(ch) < 160) else f"\\x{ord(ch):02x}"
                   for ch in text)


def console() -> Console:
    # Created per call so that output follows sys.stdout (swapped by test runners).
    return _PlainConsole(highlight=False, markup=False, emoji=False)


def emit_json(data: Any) -> None:
    """Strict JSON on stdout: NaN and infinities (not valid JSON) become null."""
    sys.stdout.write(strict_json.dumps(data, indent=2, default=str))


def emit(s: AppState, data: Any, human: Callable[[], None]) -> None:
    """JSON with ``--json``, else the human rendering."""
    if s.json:
        emit_json(data)
    else:
        human()
