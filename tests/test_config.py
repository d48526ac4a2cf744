"""Stage configs: documented fields, validation quoting bad values, TOML files and --set overrides."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest
import tomllib

from s2s.core.config import Config, describe, load_config, option, parse_set, to_toml
from s2s.core.errors import ConfigError


@dataclass(frozen=True)
class OptimConfig(Config):
    lr: float = option(3e-4, "Learning rate.", gt=0)
    betas: tuple[float, float] = option((0.9, 0.999), "Adam betas.")


@dataclass(frozen=True)
class DemoConfig(Config):
    model: Literal["bicycle", "ddm", "trans"] = option("trans", "Model family.")
    epochs: int = option(10, "Training epochs.", ge=1)
    surfaces: tuple[str, ...] = option(("asphalt",), "Surfaces to train on.")
    dataset: str | None = option(None, "Dataset ref; none = newest.")
    seed: int = option(0, "Seed.")
    optim: OptimConfig = option(default_factory=lambda: OptimConfig(lr=1e-3), doc="Optimiser.")

    def validate(self) -> None:
        if self.model == "bicycle" and self.epochs > 100:
            raise ConfigError(f"DemoConfig.epochs = {self.epochs}: the bicycle model needs at most 100")


def test_defaults_construct_and_coerce() -> None:
    cfg = DemoConfig()
    assert cfg.optim.lr == 1e-3 and cfg.surfaces == ("asphalt",)
    assert isinstance(DemoConfig(epochs=3).epochs, int)
    assert DemoConfig.from_dict({"optim": {"lr": 1}}).optim.lr == 1.0  # int accepted for a float field


@pytest.mark.parametrize("kwargs, message", [
    ({"epochs": 0}, "DemoConfig.epochs = 0: must be >= 1"),
    ({"epochs": "ten"}, "DemoConfig.epochs = 'ten': expected int"),
    ({"epochs": True}, "DemoConfig.epochs = True: expected int"),
    ({"model": "mlp"}, "DemoConfig.model = 'mlp': must be one of 'bicycle', 'ddm', 'trans'"),
    ({"model": "bicycle", "epochs": 500}, "DemoConfig.epochs = 500: the bicycle model needs at most 100"),
])
def test_bad_values_are_refused_quoting_the_value(kwargs, message) -> None:
    with pytest.raises(ConfigError) as err:
        DemoConfig(**kwargs)
    assert str(err.value) == message


def test_nested_bad_value_names_the_nested_field() -> None:
    with pytest.raises(ConfigError, match=r"^DemoConfig.optim.lr = -1.0: must be > 0"):
        DemoConfig.from_dict({"optim": {"lr": -1}})


def test_precedence_defaults_file_set_flags(tmp_path: Path) -> None:
    file = tmp_path / "demo.toml"
    file.write_text('model = "ddm"\nepochs = 5\nseed = 7\n[optim]\nlr = 0.01\n')
    cfg = load_config(DemoConfig, file=file, sets=["epochs=6", "optim.lr=0.02"], flags={"seed": 3, "model": None})
    assert (cfg.model, cfg.epochs, cfg.seed, cfg.optim.lr) == ("ddm", 6, 3, 0.02)
    # A nested override keeps the nested default instance's other fields (betas here).
    assert cfg.optim.betas == (0.9, 0.999)


def test_set_values_are_read_as_toml_else_as_strings() -> None:
    assert parse_set("optim.lr=1e-3") == {"optim": {"lr": 1e-3}}
    assert parse_set("surfaces=['asphalt', 'ice']") == {"surfaces": ["asphalt", "ice"]}
    assert parse_set("model=ddm") == {"model": "ddm"}
    assert load_config(DemoConfig, sets=["dataset=telemetry:v2"]).dataset == "telemetry:v2"
    assert load_config(DemoConfig, sets=["dataset=none"]).dataset is None


@pytest.mark.parametrize("item, message", [
    ("epochs", "expected key=value"),
    ("=3", "expected key=value"),
    ("nope=1", "unknown key 'nope' for DemoConfig; valid keys: model, epochs"),
    ("optim.nope=1", "unknown key 'optim.nope' for OptimConfig"),
    ("epochs=1.5", "--set epochs=1.5: epochs = 1.5: expected int"),
    ("optim=3", "optim must be a table"),
])
def test_bad_overrides_name_the_override(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        load_config(DemoConfig, sets=[item])


def test_bad_config_files_are_reported_in_one_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text("epochs = = 3\n")
    with pytest.raises(ConfigError, match=r"broken.toml: invalid TOML"):
        load_config(DemoConfig, file=broken)
    with pytest.raises(ConfigError, match="missing.toml: not found"):
        load_config(DemoConfig, file=tmp_path / "missing.toml")
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("epochs = 'many'\n")
    with pytest.raises(ConfigError, match=r"wrong.toml: epochs = 'many': expected int"):
        load_config(DemoConfig, file=wrong)


def test_printed_toml_documents_every_field_and_loads_back(tmp_path: Path) -> None:
    cfg = load_config(DemoConfig, sets=["model=ddm", "optim.lr=0.5", "dataset=ds:v1"])
    text = to_toml(cfg)
    assert "# Learning rate." in text and "# Model family." in text
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    assert load_config(DemoConfig, file=path) == cfg
    assert tomllib.loads(text)["optim"]["lr"] == 0.5


def test_describe_lists_nested_keys_with_docs() -> None:
    rows = {r["key"]: r for r in describe(DemoConfig)}
    assert rows["optim.lr"]["doc"] == "Learning rate." and rows["epochs"]["default"] == 10


def test_configs_are_frozen() -> None:
    with pytest.raises(AttributeError):
        DemoConfig().epochs = 3  # type: ignore[misc]


@dataclass(frozen=True)
class OptionalConfig(Config):
    limit: int | None = option(5, "A limit; none = unlimited.")
    mode: str | None = option(None, "A mode.", choices=("a", "b"))
    flag: Literal[0, 1] = option(0, "Zero or one.")


def test_unset_optionals_round_trip_through_printed_toml(tmp_path: Path) -> None:
    cfg = load_config(OptionalConfig, sets=["limit=none", "mode=b"])
    assert cfg.limit is None and cfg.mode == "b"
    (tmp_path / "c.toml").write_text(to_toml(cfg))
    assert load_config(OptionalConfig, file=tmp_path / "c.toml") == cfg


def test_literals_do_not_accept_lookalike_types() -> None:
    for bad in (True, 1.0):
        with pytest.raises(ConfigError, match="must be one of"):
            OptionalConfig(flag=bad)


def test_a_partial_nested_table_builds_over_the_field_default_everywhere() -> None:
    assert DemoConfig(optim={"betas": [0.5, 0.5]}).optim.lr == 1e-3
    assert DemoConfig.from_dict({"optim": {"betas": [0.5, 0.5]}}).optim.lr == 1e-3
