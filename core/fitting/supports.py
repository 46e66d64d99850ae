"""Floors, pedestals, chairs and stray objects found and removed from a scan (docs/fit-a-scan.md,
"Real scans"): large planar patches by RANSAC (:func:`find_planes`), then every point cluster
detached from the person (:func:`remove_supports`). A body has no flat patch of that size.

Every neighbourhood query here has a bounded number of neighbours whatever the cloud's density
(:func:`cluster_labels` connects voxel representatives, not points): a depth sensor's points are
~1.5 mm apart at 1 m, where a 3 cm radius holds over a thousand of them.
"""

from __future__ import annotations

import numpy as np


def _plane_from(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        return None
    n = n / norm
    return n, float(n @ p[0])


def find_planes(points: np.ndarray, seed: int = 0, threshold_m: float | np.ndarray = 0.008, min_extent_m: float = 0.3,
                min_fraction: float = 0.02, max_planes: int = 8, iterations: int = 300) -> list[dict]:
    """Large planar patches of a cloud (RANSAC, one plane at a time, inliers removed): each
    {normal, offset, inliers (indices), extent (m, m)}. A patch counts only if its inliers span
    ``min_extent_m`` in both directions of the plane after dropping stray inliers (the largest
    connected piece) and fill at least half of that extent: a floor, a table top, the faces of a
    box; never a body part, nor a plane slicing a body along thin curves. ``threshold_m``: the inlier
    distance, one for all or one a point (a depth sensor's noise grows with the square of depth)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    tol_all = np.broadcast_to(np.asarray(threshold_m, dtype=np.float64), (len(points),))
    remaining = np.arange(len(points))
    planes: list[dict] = []
    for _ in range(max_planes):
        if len(remaining) < 100:
            break
        pts, tol = points[remaining], tol_all[remaining]
        best, best_count = None, 0
        # local triples (a seed and two of its 40 nearest neighbours) find a face of a box that
        # holds a few percent of the points, where uniform triples almost never do
        seeds = rng.integers(0, len(pts), size=iterations)
        nbrs = cKDTree(pts).query(pts[seeds], k=min(40, len(pts)))[1]
        picks = np.stack([seeds, *(nbrs[np.arange(iterations), rng.integers(1, nbrs.shape[1], iterations)]
                                   for _ in range(2))], axis=1)
        # candidates are scored on a fixed random subset (preemptive RANSAC): 20,000 points rank 300
        # planes as well as 150,000 do, in a seventh of the time
        probe = rng.choice(len(pts), min(len(pts), 20_000), replace=False)
        p_pts, p_tol = pts[probe], tol[probe]
        for tri in picks:
            plane = _plane_from(pts[tri])
            if plane is None:
                continue
            count = int((np.abs(p_pts @ plane[0] - plane[1]) < p_tol).sum())
            if count > best_count:
                best, best_count = plane, count
        if best is None or best_count * len(pts) / len(probe) < max(min_fraction * len(points), 50):
            break
        n, d = best
        inl = np.flatnonzero(np.abs(pts @ n - d) < tol)
        # refine by least squares on the inliers, then keep the largest connected piece of the patch
        c = pts[inl].mean(0)
        n = np.linalg.svd(pts[inl] - c, full_matrices=False)[2][2]
        d = float(n @ c)
        inl = np.flatnonzero(np.abs(pts @ n - d) < tol)
        spacing = float(np.median(cKDTree(pts[inl]).query(pts[inl], k=2)[0][:, 1])) if len(inl) > 2 else float(tol.min())
        inl = inl[_largest_cluster(pts[inl], max(4 * spacing, 0.02))]
        # a flat surface's inliers hug the plane within the measurement noise (median residual ~0.7 sigma); a
        # curved one (a torso's front seen by a depth camera, inside a noise-wide band) fills the band evenly, its
        # median residual half the band (a sensor-noise band took 58 % of a depth view's body for a "plane"
        # before this test); the median is not moved by the few points of a neighbouring surface
        if float(np.median(np.abs(pts[inl] @ n - d))) > 0.3 * float(np.median(tol[inl])):
            break
        u = np.linalg.svd(pts[inl] - pts[inl].mean(0), full_matrices=False)[2]
        proj = (pts[inl] - pts[inl].mean(0)) @ u[:2].T
        extent = np.percentile(proj, 98, axis=0) - np.percentile(proj, 2, axis=0)
        # a prop's face fills its extent; a plane that slices a body meets it along thin curves
        cell = max(0.03, 3 * spacing)
        occupied = len(np.unique(np.floor((proj - proj.min(0)) / cell).astype(np.int64), axis=0))
        fill = occupied / max(1.0, float(np.prod(np.ceil(extent / cell))))
        if extent.min() < min_extent_m or fill < 0.5:
            # the best plane is not a prop: the remaining points have no large flat patch
            break
        planes.append({"normal": n, "offset": d, "inliers": remaining[inl], "extent": extent.tolist(), "fill": fill})
        remaining = np.delete(remaining, inl)
    return planes


def _largest_cluster(points: np.ndarray, radius: float) -> np.ndarray:
    """Indices of the largest connected cluster (points within ``radius`` are connected)."""
    labels = cluster_labels(points, radius)
    return np.flatnonzero(labels == np.bincount(labels).argmax())


def cluster_labels(points: np.ndarray, radius: float) -> np.ndarray:
    """Connected components of a cloud whose points within ``radius`` are connected, with bounded
    work per point: the points are binned into cells of ``radius / 2`` (a cell's points are within
    ``radius`` of each other) and the cells' first points connected within ``radius`` plus a cell's
    diagonal, so two points within ``radius`` always join (a cell touches at most ~200 others, however
    dense the cloud: a Kinect frame's 3 cm neighbourhoods held ~1,000 points each and took 17 GB)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    from .sensor import voxel_keys

    cell = radius / 2.0
    _, first, inverse = np.unique(voxel_keys(points - points.min(0), cell), return_index=True, return_inverse=True)
    reps = points[first]
    pairs = cKDTree(reps).query_pairs(radius + cell * np.sqrt(3.0), output_type="ndarray")
    m = len(reps)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    return connected_components(graph, directed=False)[1][inverse.reshape(-1)]


def _hem(points: np.ndarray, normals: np.ndarray, plane: dict, others: np.ndarray, rest: np.ndarray) -> bool:
    """Whether a plane is the underside of the person's clothes rather than a prop: its outward side
    (the scan's normals there) faces away from the rest of the scan, and scan points hang just
    beyond it within its patch - the bottom of a coat, skirt or dress with the legs below it. A
    prop's underside (a floor slab's or pedestal's bottom) has nothing below it; a support's top
    faces the person. Removing a hem as a support cut the legs below it off as a stray cluster.
    ``others``: the points on no plane; ``rest``: their median."""
    from scipy.spatial import cKDTree

    inl = points[plane["inliers"]]
    n = plane["normal"] * np.sign(float(np.mean(normals[plane["inliers"]] @ plane["normal"])) or 1.0)
    centre = inl.mean(0)
    to_rest = rest - centre
    # a hem has the rest of the scan straight behind it (within ~35 degrees); a floor, a pedestal's
    # top or a seat faces the person, and a prop's side face (a chair's front, legs before it) has it aside
    if float(to_rest @ -n) < 0.8 * float(np.linalg.norm(to_rest)):
        return False
    h = (others - centre) @ n
    near = (h > 0.015) & (h < 0.06)
    if not near.any():
        return False
    foot = others[near] - h[near, None] * n  # projected onto the plane
    under = cKDTree(inl).query(foot, distance_upper_bound=0.03)[0] < 0.03
    return int(under.sum()) >= max(30, int(0.01 * len(inl)))


def remove_supports(points: np.ndarray, seed: int = 0, keep_fraction: float = 0.1,
                    normals: np.ndarray | None = None, tolerance_m: float | np.ndarray = 0.0,
                    far_m: float = 0.3) -> tuple[np.ndarray, dict]:
    """Boolean mask of the person's points: large planes removed (floor, pedestal, chair, stool
    faces) with a margin, then every cluster smaller than ``keep_fraction`` of the largest and
    more than 10 cm from it (a prop's leftovers, a stray object). With oriented ``normals`` (a mesh
    scan), the flat bottom of a garment with legs below it is no support (:func:`_hem`): it joins the
    legs to the person while the clusters are found, then its own points go. ``tolerance_m``: the
    measurement noise to allow beyond the plane's own thickness, one for all or one a point (a depth
    sensor's, core.fitting.sensor.depth_noise_m). Returns (mask, report)."""
    planes = find_planes(points, seed=seed, threshold_m=0.008 + np.asarray(tolerance_m, dtype=np.float64))
    hem_planes = []
    if normals is not None and planes:
        in_planes = np.zeros(len(points), dtype=bool)
        for pl in planes:
            in_planes[pl["inliers"]] = True
        others = points[~in_planes]
        if len(others) >= 100:
            rest = np.median(others, axis=0)
            hem = [_hem(points, normals, pl, others, rest) for pl in planes]
            hem_planes = [pl for pl, h in zip(planes, hem, strict=True) if h]
            planes = [pl for pl, h in zip(planes, hem, strict=True) if not h]
    keep = np.ones(len(points), dtype=bool)
    for pl in planes:
        # the plane itself, a finger's width thick: what touches it (soles, a seat) loses a few mm
        keep &= ~((np.abs(points @ pl["normal"] - pl["offset"]) < 0.012 + np.asarray(tolerance_m))
                  & _near(points, points[pl["inliers"]], 0.02))
    # a hem's own points are the garment's closing surface, not the body: they go too, but only
    # after the clusters are found, through them the legs below stay joined to the person
    hem_points = np.zeros(len(points), dtype=bool)
    for pl in hem_planes:
        hem_points[pl["inliers"]] = keep[pl["inliers"]]
    clusters = 0
    if keep.sum() >= 100:
        idx = np.flatnonzero(keep)
        from scipy.spatial import cKDTree

        spacing = float(np.median(cKDTree(points[idx]).query(points[idx], k=2)[0][:, 1]))
        labels = cluster_labels(points[idx], max(5 * spacing, 0.03))
        sizes = np.bincount(labels)
        big = sizes >= keep_fraction * sizes.max()
        # a small cluster near the person is the person (a hand seen apart from the body in a depth
        # view, a foot on the other side of a removed seat); only far ones are props or strays. A large
        # cluster far from the person (``far_m``) is what is left of a room: a table's legs, a wall's
        # strip beside a corner (a Kinect frame kept 9,000 such points 1.2-1.5 m behind the person)
        main = cKDTree(points[idx[labels == sizes.argmax()]])
        for c in range(len(sizes)):
            if c == sizes.argmax():
                continue
            gap = main.query(points[idx[labels == c]], distance_upper_bound=max(far_m, 0.1))[0].min()
            big[c] = gap < 0.1 or (big[c] and gap < far_m)
        clusters = int((~big).sum())
        keep[idx[~big[labels]]] = False
    keep &= ~hem_points
    report = {"planes": [{"normal": pl["normal"].round(3).tolist(), "offset": round(float(pl["offset"]), 4),
                          "points": int(len(pl["inliers"])),
                          "extent_m": [round(e, 2) for e in pl["extent"]], "fill": round(pl["fill"], 2)}
                         for pl in planes],
              "removed_points": int((~keep).sum()), "removed_clusters": clusters, "garment_hems": len(hem_planes)}
    return keep, report


def _near(points: np.ndarray, patch: np.ndarray, radius: float) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(patch).query(points, distance_upper_bound=radius)[0] < radius
