"""Which PyBullet car a policy meets: the one its dynamics model was distilled from."""

from __future__ import annotations

from s2s.core.errors import S2SError
from s2s.core.registry import Registry, Version
from s2s.core.sim import Rates, VehicleParams


def car_of(registry: Registry, dynamics: Version) -> tuple[VehicleParams, Rates]:
    """The vehicle and rates of the dataset ``dynamics`` was distilled from (the defaults without one)."""
    dataset = dataset_of(registry, dynamics)
    return dataset_car(dataset) if dataset else (VehicleParams(), Rates())


def dataset_of(registry: Registry, dynamics: Version) -> Version | None:
    """The (first) dataset ``dynamics`` was distilled from; None when it was removed or never recorded."""
    for parent in dynamics.parents:
        try:
            version = registry.resolve(parent)
        except S2SError:
            continue  # a removed parent
        if version.kind == "dataset":
            return version
    return None


def dataset_car(dataset: Version) -> tuple[VehicleParams, Rates]:
    """The vehicle and rates a dataset was recorded with."""
    return (VehicleParams.from_dict(dataset.config.get("vehicle", {}), source=f"dataset {dataset.ref}"),
            Rates.from_dict(dataset.config.get("rates", {}), source=f"dataset {dataset.ref}"))
