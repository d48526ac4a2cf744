"""Fuzzing the loaders of everything a user hands s2s — track files, scene JSON, TOML configs, ref strings:
whatever the input, they return a value or raise the project's own error (an S2SError), never anything else.

Inputs are random JSON / TOML / text, and valid files with one value swapped for a random one (which reach
deeper into the loaders than random documents do).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from s2s.core.config import load_config
from s2s.core.errors import S2SError
from s2s.core.registry.refs import Ref
from s2s.core.scenes.gpudrive import load_gpudrive_scene
from s2s.core.stages.train import TrainConfig
from s2s.core.track.io import load_track
from tests.conftest import REPO

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SCENE = json.loads((REPO / "tests/data/gpudrive-format/agent-agent-collision.json").read_text())
TRACK = {"format": "s2s.track/1", "name": "t", "closed": True, "x_m": [0, 50, 50, 0], "y_m": [0, 0, 50, 50],
         "w_left_m": [5, 5, 5, 5], "w_right_m": [5, 5, 5, 5]}

scalars = st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=8)
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) |
                           st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


def paths_in(value: object, prefix: tuple = ()) -> list[tuple]:
    """Every key path inside a JSON document (lists shortened to their first two items)."""
    found = [prefix] if prefix else []
    if isinstance(value, dict):
        for key, item in value.items():
            found += paths_in(item, (*prefix, key))
    elif isinstance(value, list):
        for i, item in enumerate(value[:2]):
            found += paths_in(item, (*prefix, i))
    return found


def replaced(document: object, path: tuple, value: object) -> object:
    doc = json.loads(json.dumps(document))
    cursor = doc
    for key in path[:-1]:
        cursor = cursor[key]
    cursor[path[-1]] = value
    return doc


def mutations(document: object) -> st.SearchStrategy:
    return st.tuples(st.sampled_from(paths_in(document)), json_values).map(lambda pv: replaced(document, *pv))


def loads_or_refuses(load, text: str, suffix: str) -> None:  # noqa: ANN001
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"input{suffix}"
        path.write_text(text)
        try:
            load(path)
        except S2SError:
            pass


@FUZZ
@given(st.one_of(mutations(TRACK), json_values))
def test_track_json_loader(document: object) -> None:
    loads_or_refuses(load_track, json.dumps(document), ".json")


@FUZZ
@given(st.lists(st.lists(st.one_of(st.floats(allow_nan=True).map(repr), st.text(max_size=5)), max_size=6),
                max_size=8),
       st.sampled_from(["x_m,y_m,w_left_m,w_right_m", "# x_m,y_m,w_tr_right_m,w_tr_left_m", "x_m,y_m", "",
                        "# closed: false\nx_m,y_m,w_left_m,w_right_m,v_ref_mps"]))
def test_track_csv_loader(rows: list[list[str]], header: str) -> None:
    loads_or_refuses(load_track, header + "\n" + "\n".join(",".join(r) for r in rows), ".csv")


@FUZZ
@given(st.one_of(mutations(SCENE), json_values))
def test_scene_json_loader(document: object) -> None:
    loads_or_refuses(load_gpudrive_scene, json.dumps(document), ".json")


@FUZZ
@given(st.text(max_size=200))
def test_loaders_on_arbitrary_text(text: str) -> None:
    for load, suffix in ((load_track, ".json"), (load_track, ".csv"), (load_gpudrive_scene, ".json")):
        loads_or_refuses(load, text, suffix)


toml_keys = st.sampled_from(["steps", "obs", "ppo.lr", "env.worlds", "env.reward.heading", "policy", "ppo",
                             "seed", "nope", "env.reward", "max_minutes"])
toml_values = st.sampled_from(["1", "-1", "0.5", "nan", "inf", '"x"', "true", "[1, 2]", "{a = 1}", "1e99",
                               '"full"', "2026-12-13", "= =", '"'])


@FUZZ
@given(st.lists(st.tuples(toml_keys, toml_values), max_size=5), st.text(max_size=30))
def test_toml_config_loader(pairs: list[tuple[str, str]], junk: str) -> None:
    text = "\n".join(f"{k} = {v}" for k, v in pairs) + "\n" + junk
    loads_or_refuses(lambda path: load_config(TrainConfig, file=path), text, ".toml")


@FUZZ
@given(st.lists(st.tuples(toml_keys, toml_values), max_size=4))
def test_set_overrides(pairs: list[tuple[str, str]]) -> None:
    try:
        load_config(TrainConfig, sets=[f"{k}={v}" for k, v in pairs])
    except S2SError:
        pass


@FUZZ
@given(st.one_of(st.text(max_size=40), st.from_regex(r"[a-z0-9._-]{0,12}(:|@)[a-z0-9:]{0,70}", fullmatch=True)))
def test_ref_parser(text: str) -> None:
    try:
        ref = Ref.parse(text)
    except S2SError:
        return
    assert Ref.parse(str(ref)) == ref  # what parses prints back to the same ref
