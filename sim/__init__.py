"""The plant: MJCF of the slave device, its variants, the sensor model, the physics/control ratio."""

from sim.params import VARIANTS, AxisParams, BacklashParams, PlantParams, SensorParams
from sim.plant import Encoder, Plant, substeps

__all__ = [
    "VARIANTS",
    "AxisParams",
    "BacklashParams",
    "Encoder",
    "Plant",
    "PlantParams",
    "SensorParams",
    "substeps",
]
