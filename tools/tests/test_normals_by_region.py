"""tools/normals_by_region.py: face-normal error of an output against its target, by handle region."""

import json

import numpy as np
import pytest

import normals_by_region as nbr

# A 5 x 5 grid of vertices in the z = 0 plane, two triangles a square (32); vertex 0 and 24 are its corners.
N = 5
GRID = np.array([[x, y, 0.0] for y in range(N) for x in range(N)])
FACES = np.array([f for y in range(N - 1) for x in range(N - 1)
                  for f in ([y * N + x, y * N + x + 1, (y + 1) * N + x + 1],
                            [y * N + x, (y + 1) * N + x + 1, (y + 1) * N + x])])


def write_obj(path, vertices, faces):
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in vertices)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))


def test_regions_split_handle_faces_their_ring_and_the_rest_and_weigh_errors_by_area():
    assert nbr.region_errors(GRID, GRID, FACES, {0}) == {"handle": 0.0, "ring": 0.0, "rest": 0.0}
    lifted = GRID.copy()
    lifted[0, 2] = 1.0  # tilts exactly the two faces at vertex 0
    errors = nbr.region_errors(GRID, lifted, FACES, {0})
    assert errors["handle"] > 0.1 and errors["ring"] == 0.0 and errors["rest"] == 0.0
    # Faces [0, 1, 6] and [0, 6, 5] turn by 45 degrees (their normals' z is 1/sqrt 2): both 1 - 0.7071.
    assert abs(errors["handle"] - (1 - 1 / np.sqrt(2))) < 1e-12


def test_the_script_reads_an_evaluate_folder(tmp_path, capsys):
    pair = tmp_path / "pairs-x" / "val-real" / "0000"
    pair.mkdir(parents=True)
    write_obj(pair / "target.obj", GRID, FACES)
    lifted = GRID.copy()
    lifted[24, 2] = 1.0
    for handles, vertices in (("release", [0]), ("free", [24])):
        (pair / f"handles_{handles}.json").write_text(json.dumps({"handles": [{"vertices": vertices, "target": [0, 0, 0]}]}))
        write_obj(pair / f"m_{handles}.obj", lifted, FACES)
    nbr.main(["--out", str(tmp_path), "--tag", "m"])
    out = capsys.readouterr().out.splitlines()
    rest = nbr.region_errors(GRID, lifted, FACES, {0})["rest"]  # the far corner's two faces among the rest
    assert rest > 0.01
    assert out[0] == f"release (1 pairs, handle faces 6 % of the faces): handle 0.0000, ring 0.0000, rest {rest:.4f}"
    lost = 100 * 2 * (1 - 1 / np.sqrt(2)) / 32  # two of the 32 faces at 45 degrees
    assert out[1] == f"  FNC points lost: handle 0.00, ring 0.00, rest {lost:.2f} (FNC {100 - lost:.2f})"
    assert out[2] == "free (1 pairs, handle faces 6 % of the faces): handle 0.2929, ring 0.0000, rest 0.0000"


def test_the_points_lost_by_region_add_up_to_what_fnc_misses():
    rng = np.random.default_rng(3)
    noisy = GRID + rng.normal(scale=0.2, size=GRID.shape)
    lost = nbr.fnc_lost(GRID, noisy, FACES, {0, 12})
    n, m = nbr.face_normals(GRID, FACES), nbr.face_normals(noisy, FACES)
    fnc = np.abs((n * m).sum(1)).mean()
    assert sum(lost.values()) == pytest.approx(100 * (1 - fnc), rel=1e-12)
    assert all(v > 0 for v in lost.values())
    flipped = GRID[:, [1, 0, 2]]  # every normal reversed: FNC counts |n . n'|, so nothing is lost
    assert sum(nbr.fnc_lost(GRID, flipped, FACES, {0}).values()) == pytest.approx(0.0, abs=1e-12)
