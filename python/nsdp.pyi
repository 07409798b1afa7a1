"""Neural Shape Deformation Priors on the CPU (SPEC 11): deform triangle meshes from a few handles.

Arrays in, arrays out: vertices are (N, 3) float32 or float64 arrays (read in place, any strides), faces (F, 3)
integer arrays; anything with ``.vertices`` and ``.faces`` (an ``nsdp.Mesh``, a ``trimesh.Trimesh``, a
``Deformation``) stands for both. The GIL is released while the networks and solvers run. Bad input raises
``ValueError`` with the message ``nsdp`` on the command line prints; a failed write raises ``OSError``.
"""

import os
from typing import Any, Literal, Mapping, Optional, Protocol, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

class _HasVerticesAndFaces(Protocol):
    @property
    def vertices(self) -> Any: ...
    @property
    def faces(self) -> Any: ...

Vertices = Union[npt.NDArray[np.float32], npt.NDArray[np.float64], npt.ArrayLike, _HasVerticesAndFaces]
Faces = Optional[npt.ArrayLike]
#: A handle file (SPEC 5): a dict, its JSON text, or the path of a JSON file.
Handles = Union[Mapping[str, Any], str, os.PathLike]
Method = Literal["nsdp", "arap", "harmonic"]
RefineMode = Optional[Literal["arap", "none"]]
Points = Union[None, int, Literal["vertices"]]
Normalize = Literal["auto", "none"]
Up = Literal["z", "y"]
PathLike = Union[str, os.PathLike]

class Mesh:
    """A triangle mesh read by ``read_mesh``."""

    @property
    def vertices(self) -> npt.NDArray[np.float64]:
        """Vertex positions, (N, 3), in file order."""
    @property
    def faces(self) -> npt.NDArray[np.int64]:
        """Triangles, (F, 3), 0-based (polygons fan-triangulated)."""

class Deformation:
    """One deformation's result."""

    @property
    def vertices(self) -> npt.NDArray[np.float64]:
        """The deformed vertices, (N, 3), in the source's units and vertex order."""
    @property
    def faces(self) -> npt.NDArray[np.int64]:
        """The source's faces, (F, 3)."""
    @property
    def miss_before(self) -> Tuple[float, float]:
        """(RMS, max) distance of the handle vertices to their targets before the refinement, model units."""
    @property
    def miss_after(self) -> Tuple[float, float]:
        """(RMS, max) distance of the handle vertices to their targets in the output, model units."""
    @property
    def handle_count(self) -> int:
        """Number of handle vertices (pinned ones included)."""

class Canonical:
    """A source mesh after the backward network; deform it as often as you like."""

    def deform(
        self,
        handles: Handles,
        *,
        method: Method = "nsdp",
        refine: RefineMode = None,
        lambda_: Optional[float] = None,
        iterations: Optional[int] = None,
        energy: Optional[str] = None,
    ) -> Deformation:
        """Deforms the source for ``handles`` (the CLI's ``--method``, ``--refine``, ``--lambda``, ``--iterations``, ``--energy``)."""
    @property
    def cloud_len(self) -> int:
        """Number of points in the backward encoder's cloud."""
    @property
    def vertices(self) -> npt.NDArray[np.float64]:
        """The source's vertices, (N, 3), in their own units."""
    @property
    def faces(self) -> npt.NDArray[np.int64]:
        """The source's faces, (F, 3)."""
    @property
    def canonical_vertices(self) -> npt.NDArray[np.float64]:
        """The canonical pose of every source vertex, (N, 3), model space."""

class Deformer:
    """A model ready to deform meshes; usable from several threads at once."""

    def __init__(self, model: Optional[PathLike] = None, threads: Optional[int] = None) -> None:
        """``model``: a safetensors model file, ``None`` for the embedded model; ``threads``: worker threads (default all cores)."""
    def canonicalize(
        self,
        vertices: Vertices,
        faces: Faces = None,
        *,
        normalize: Normalize = "auto",
        up: Up = "z",
        scale: Optional[float] = None,
        points: Points = None,
        seed: int = 0,
    ) -> Canonical:
        """Runs the backward network on the source once (the CLI's ``--normalize``, ``--up``, ``--scale``, ``--points``, ``--seed``)."""

def deform(
    vertices: Vertices,
    faces: Faces,
    handles: Handles,
    *,
    model: Optional[PathLike] = None,
    threads: Optional[int] = None,
    method: Method = "nsdp",
    refine: RefineMode = None,
    lambda_: Optional[float] = None,
    iterations: Optional[int] = None,
    energy: Optional[str] = None,
    normalize: Normalize = "auto",
    up: Up = "z",
    scale: Optional[float] = None,
    points: Points = None,
    seed: int = 0,
) -> Deformation:
    """Deforms a mesh once with a fresh ``Deformer`` (the baselines run no network)."""

def deform_file(
    mesh: PathLike,
    handles: PathLike,
    output: PathLike,
    *,
    model: Optional[PathLike] = None,
    threads: Optional[int] = None,
    method: Method = "nsdp",
    refine: RefineMode = None,
    lambda_: Optional[float] = None,
    iterations: Optional[int] = None,
    energy: Optional[str] = None,
    normalize: Normalize = "auto",
    up: Optional[Up] = None,
    scale: Optional[float] = None,
    points: Points = None,
    seed: int = 0,
) -> Deformation:
    """``nsdp deform --mesh MESH --handles HANDLES -o OUTPUT``: the same bytes for the same options."""

def read_mesh(path: PathLike) -> Mesh:
    """Reads a .obj, .ply, .gltf or .glb file as the CLI does."""

def write_mesh(path: PathLike, vertices: Vertices, faces: Faces = None) -> None:
    """Writes a mesh file (plain geometry), its format by extension, atomically."""
