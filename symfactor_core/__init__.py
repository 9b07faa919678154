"""symfactor_core: symmetry-factored statistical modelling of 3D head shape (headless).

Never imports Qt, VTK or pyvista.
"""

from .errors import (
    Cancelled,
    FittingError,
    LandmarkError,
    MeshInputError,
    ModelFileError,
    SymfactorError,
    TopologyError,
)
from .topology import SymmetricTopology

__version__ = "0.1.0"

__all__ = [
    "SymmetricTopology",
    "SymfactorError",
    "TopologyError",
    "MeshInputError",
    "ModelFileError",
    "FittingError",
    "LandmarkError",
    "Cancelled",
    "__version__",
]
