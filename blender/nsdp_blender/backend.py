"""How the add-on runs a deformation (SPEC 12): the `nsdp` Python package in Blender's own Python when it can
be imported, else the `nsdp` binary on temporary files. Both take the same inputs and give the same numbers
(the package's results equal `nsdp deform`'s); only the package keeps the backward network's result between
deformations of one mesh.
"""

import json
import os
import shutil
import subprocess
import tempfile

try:  # the package, where Blender's Python can import it (same Python version as the wheel)
    import nsdp as _package
except ImportError:  # pragma: no cover - depends on the installation
    _package = None


class DeformError(Exception):
    """A deformation that nsdp refused (its one-line message) or that could not run."""


def package_available():
    return _package is not None


def binary_path(configured=""):
    """The `nsdp` binary: the add-on's preference, else `$NSDP_BIN`, else `nsdp` on PATH; None if none."""
    for candidate in (configured, os.environ.get("NSDP_BIN", "")):
        if candidate and os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    return shutil.which("nsdp")


def choose(preference, configured_binary=""):
    """`"package"` or `"binary"` for the preference `auto`/`package`/`binary`; DeformError if it cannot run."""
    if preference in ("auto", "package") and package_available():
        return "package"
    if preference == "package":
        raise DeformError("the nsdp Python package cannot be imported by Blender's Python (see the README)")
    if binary_path(configured_binary) is None:
        raise DeformError("neither the nsdp Python package nor an nsdp binary was found (set the binary's path)")
    return "binary"


class Options:
    """The CLI's method and refinement options: method nsdp/arap/harmonic, refine None/arap/none, λ, iterations."""

    def __init__(self, method="nsdp", refine=None, lambda_=None, iterations=None):
        self.method, self.refine, self.lambda_, self.iterations = method, refine, lambda_, iterations

    def keywords(self):
        kw = {"method": self.method}
        if self.refine is not None:
            kw["refine"] = self.refine
        if self.lambda_ is not None:
            kw["lambda_"] = self.lambda_
        if self.iterations is not None:
            kw["iterations"] = self.iterations
        return kw

    def flags(self):
        flags = ["--method", self.method]
        if self.refine is not None:
            flags += ["--refine", self.refine]
        if self.lambda_ is not None:
            flags += ["--lambda", repr(float(self.lambda_))]
        if self.iterations is not None:
            flags += ["--iterations", str(int(self.iterations))]
        return flags


class Result:
    def __init__(self, vertices, miss_before, miss_after, backend):
        self.vertices, self.miss_before, self.miss_after, self.backend = vertices, miss_before, miss_after, backend


_cache = {"deformer": None, "key": None, "canonical": None}


def deform_package(vertices, faces, handles, options):
    """Deforms with the package; the canonicalisation is kept while the source (its bytes) stays the same."""
    import numpy as np

    if _cache["deformer"] is None:
        _cache["deformer"] = _package.Deformer()
    key = (vertices.tobytes(), np.asarray(faces).tobytes())
    if _cache["key"] != key:
        _cache["canonical"] = _cache["deformer"].canonicalize(vertices, faces)
        _cache["key"] = key
    try:
        r = _cache["canonical"].deform(handles, **options.keywords())
    except ValueError as e:
        raise DeformError(str(e)) from None
    return Result(r.vertices, r.miss_before, r.miss_after, "package")


def deform_binary(vertices, faces, handles, options, binary):
    """Deforms with `nsdp deform` on an OBJ and a handle file in a temporary folder."""
    with tempfile.TemporaryDirectory(prefix="nsdp-blender-") as tmp:
        mesh, out, hfile = (os.path.join(tmp, n) for n in ("source.obj", "out.obj", "handles.json"))
        write_obj(mesh, vertices, faces)
        with open(hfile, "w") as f:
            json.dump(handles, f)
        command = [binary, "deform", "--mesh", mesh, "--handles", hfile, "-o", out, *options.flags()]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            lines = done.stderr.strip().splitlines() or [f"nsdp exited with status {done.returncode}"]
            raise DeformError(lines[-1].removeprefix("nsdp: "))
        miss = parse_miss(done.stderr)
        return Result(read_obj_vertices(out), miss[0], miss[1], "binary")


def write_obj(path, vertices, faces):
    """Vertices as the shortest decimals that read back as the same float32 (the package sees the same)."""
    with open(path, "w") as f:
        f.writelines(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in vertices.tolist())
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())


def read_obj_vertices(path):
    import numpy as np

    with open(path) as f:
        rows = [line.split()[1:4] for line in f if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def parse_miss(stderr):
    """(before, after) (RMS, max) from the line `deform` prints, or NaNs where it printed none."""
    nan = (float("nan"), float("nan"))
    for line in stderr.splitlines():
        if "miss their targets by" in line:
            numbers = [float(w.rstrip(",;")) for w in line.split() if w.rstrip(",;").replace(".", "", 1).isdigit()]
            if len(numbers) >= 5:
                return (numbers[1], numbers[2]), (numbers[3], numbers[4])
    return nan, nan


def deform(vertices, faces, handles, options, preference="auto", configured_binary=""):
    """vertices (N, 3) float32, faces (F, 3) int, handles a SPEC 5 dict in mesh units: a Result."""
    backend = choose(preference, configured_binary)
    if backend == "package":
        return deform_package(vertices, faces, handles, options)
    return deform_binary(vertices, faces, handles, options, binary_path(configured_binary))
