"""Real rigged animals (Quaternius, CC0; ../shared/animals) baked into training and validation pairs."""
from .bake import Animal
from .dataset import RealAnimals, VAL_REAL

__all__ = ["Animal", "RealAnimals", "VAL_REAL"]
