"""One training pair -> the arrays of one example (numpy only; docs/MODEL.md "Recipe").

Per pair (source, canonical, target) of one animal, surface samples share face and barycentric weights across
the three poses; space samples add eps * n_pose (each pose's own unit face normal, one eps ~ N(0, sigma^2) per
sample, half sigma=0.02 and half sigma=0.1). Handles: with probability `release_handle_prob` (>= 0.5) the
release's set (head u tail u feet of SPEC section 5), otherwise random regions and random surface patches. A
cloud sample is a handle iff its triangle's three vertices are; handle vertices are also appended to the cloud
(SPEC section 5).
"""

import numpy as np

from nsdp_mesh.sampling import face_normals, on_triangles, sample_surface

REGION_NAMES = ["head", "tail", "front-left-foot", "front-right-foot", "back-left-foot", "back-right-foot"]


def sample_queries(poses, faces, n_surface, n_space, sigmas, rng):
    """Query samples shared across poses: a list (one [n_surface + n_space, 3] array per pose).

    The first n_surface rows lie on the surface; the rest are displaced by eps along each pose's own face
    normal, eps ~ N(0, sigma^2) identical across poses, the space samples split evenly over `sigmas`.
    """
    n = n_surface + n_space
    fidx, bary = sample_surface(poses[0], faces, n, rng)
    sigma = np.zeros(n)
    groups = np.array_split(np.arange(n_surface, n), len(sigmas))
    for group, s in zip(groups, sigmas):
        sigma[group] = s
    eps = rng.standard_normal(n) * sigma
    out = []
    for verts in poses:
        normals = face_normals(verts, faces)[fidx]
        out.append(on_triangles(verts, faces, fidx, bary) + eps[:, None] * normals)
    return out


def release_handles(regions):
    """The release's handle set: head u tail u feet (SPEC section 5, partial range 0.1)."""
    return regions["head"] | regions["tail"] | regions["feet"]


def random_handles(pair, rng, tcfg):
    """A random non-empty union of named regions and surface patches, so handles can go anywhere."""
    n_vertices = len(pair.source)
    while True:
        mask = np.zeros(n_vertices, dtype=bool)
        k_regions = int(rng.integers(0, tcfg["max_random_regions"] + 1))
        k_patches = int(rng.integers(0, tcfg["max_random_patches"] + 1))
        if k_regions + k_patches == 0:
            k_patches = 1
        for name in rng.choice(REGION_NAMES, size=k_regions, replace=False):
            mask |= pair.regions[str(name)]
        lo, hi = tcfg["patch_radius"]
        for _ in range(k_patches):
            mask |= pair.random_patch(rng, float(rng.uniform(lo, hi)))
        if mask.any():
            return mask


def choose_handles(pair, rng, tcfg):
    """Handle vertices of one training pair: (bool [V], "release" | "random")."""
    if rng.random() < tcfg["release_handle_prob"]:
        mask = release_handles(pair.regions)
        if mask.any():
            return mask, "release"
    return random_handles(pair, rng, tcfg), "random"


def cloud_handle_mask(faces, fidx, vertex_mask):
    """SPEC section 5: a surface sample is a handle iff all three vertices of its triangle are."""
    return vertex_mask[faces[fidx]].all(axis=1)


def farthest_point_order(points, k):
    """The first k indices of a farthest-point ordering of `points` starting at index 0 (SPEC 5's cap on
    the appended handle vertices: lowest index on ties, as np.argmax picks)."""
    chosen = np.zeros(k, dtype=np.int64)
    dist = np.full(len(points), np.inf)
    for i in range(1, k):
        dist = np.minimum(dist, ((points - points[chosen[i - 1]]) ** 2).sum(axis=1))
        chosen[i] = int(np.argmax(dist))
    return chosen


def appended_handles(handle_mask, source, n_cloud, cap):
    """The handle vertices appended to the cloud: all of them, or with `cap` (SPEC 5) the first n_cloud of
    a farthest-point ordering of them on the source (start: the lowest index) when there are more."""
    idx = np.flatnonzero(handle_mask)
    if cap and len(idx) > n_cloud:
        idx = idx[farthest_point_order(source[idx], n_cloud)]
    return idx


def edge_queries(poses, faces, n_faces, rng, by="area"):
    """The three vertices of `n_faces` random faces of the source, per pose [3 n_faces, 3] (rows 3i..3i+2 one
    triangle): the edge and normal terms compare them between prediction and truth. `by` "area" draws faces
    in proportion to their source area, "count" every face alike (FNC, SPEC 7, is a mean over faces)."""
    if by == "count":
        fidx = rng.choice(len(faces), size=n_faces)
    elif by == "area":
        from nsdp_mesh.sampling import face_areas
        area = face_areas(poses[0], faces)
        fidx = rng.choice(len(faces), size=n_faces, p=area / area.sum())
    else:
        raise ValueError(f"edge_faces_by must be 'area' or 'count', not {by!r}")
    corners = faces[fidx].reshape(-1)
    return [p[corners] for p in poses]


def make_example(pair, rng, tcfg, n_cloud, handle_mask=None):
    """Arrays for one pair: encoder clouds (source / canonical / target), handle mask, and query triplets."""
    faces = np.asarray(pair.faces, dtype=np.int64)
    poses = [np.asarray(p, dtype=np.float64) for p in (pair.source, pair.canonical, pair.target)]
    if handle_mask is None:
        handle_mask, _ = choose_handles(pair, rng, tcfg)
    fidx, bary = sample_surface(poses[0], faces, n_cloud, rng)
    clouds = [on_triangles(v, faces, fidx, bary) for v in poses]
    mask = cloud_handle_mask(faces, fidx, handle_mask)
    if tcfg["append_handle_vertices"]:
        idx = appended_handles(handle_mask, poses[0], n_cloud, tcfg.get("cap_handle_vertices"))
        clouds = [np.concatenate([c, v[idx]]) for c, v in zip(clouds, poses)]
        mask = np.concatenate([mask, np.ones(len(idx), dtype=bool)])
    queries = sample_queries(poses, faces, tcfg["n_surface"], tcfg["n_space"], tcfg["space_sigmas"], rng)
    n_edge_faces = tcfg.get("n_edge_faces", 0)
    if n_edge_faces:  # rows after the space samples, before the handle vertices (model.squared_error)
        corners = edge_queries(poses, faces, n_edge_faces, rng, tcfg.get("edge_faces_by", "area"))
        queries = [np.concatenate([q, e]) for q, e in zip(queries, corners)]
    n_handle = tcfg["n_handle_queries"]
    if n_handle:
        idx = rng.choice(np.flatnonzero(handle_mask), size=n_handle)
        queries = [np.concatenate([q, v[idx]]) for q, v in zip(queries, poses)]
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    return {
        "cloud_source": f32(clouds[0]), "cloud_canonical": f32(clouds[1]), "cloud_target": f32(clouds[2]),
        "cloud_mask": mask,
        "query_source": f32(queries[0]), "query_canonical": f32(queries[1]), "query_target": f32(queries[2]),
        "n_surface": tcfg["n_surface"], "n_handle": n_handle, "n_edge": 3 * n_edge_faces,
    }
