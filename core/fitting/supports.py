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
                min_fraction: float = 0.02, max_planes: int = 8, iterations: int = 300, max_rejects: int = 3,
                robust_refit: bool = False) -> list[dict]:
    """Large planar patches of a cloud (RANSAC, one plane at a time, inliers removed): each
    {normal, offset, inliers (indices), extent (m, m)}. A patch counts only if its inliers span
    ``min_extent_m`` in both directions of the plane after dropping stray inliers (the largest
    connected piece) and fill at least half of their outline: a floor, a table top, the faces of a
    box; never a body part, nor a plane slicing a body along thin curves. ``threshold_m``: the inlier
    distance, one for all or one a point (a depth sensor's noise grows with the square of depth).
    A best candidate that is no patch does not end the search (stopping at the first one left a Kinect
    frame's side of a table, found two candidates later, in the person's cloud); ``max_rejects`` of them
    do. A band that is no patch leaves the pool with its points, except a flat one wider than 3 cm: it
    holds pieces of several surfaces (at 3 m a table's front and the floor before it lie in one
    noise-wide band), its plane is not proposed again and its points stay for their own surfaces (leaving
    with them, it took the table's front with it: 39 % of a 3 m frame's person cloud was the room).
    A patch holds at least ``min_fraction`` of all the points and 2 % of those left. ``robust_refit`` (a depth sensor's noise-wide
    bands): each patch's plane refitted on its own points with Tukey's weights (:func:`_tukey_plane`)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    tol_all = np.broadcast_to(np.asarray(threshold_m, dtype=np.float64), (len(points),))
    remaining = np.arange(len(points))
    planes: list[dict] = []
    rejected = 0
    rejects: list[dict] = []  # flat bands that were no patch: their planes are not proposed again
    while len(planes) < max_planes and rejected <= max_rejects and len(remaining) >= 100:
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
            if plane is None or same_surface(rejects, plane[0], plane[1], float(np.median(p_tol)), 8.0):
                continue
            count = int((np.abs(p_pts @ plane[0] - plane[1]) < p_tol).sum())
            if count > best_count:
                best, best_count = plane, count
        # a patch holds ``min_fraction`` of all the points and 2 % of those no plane holds yet: a depth view's far
        # table top is 1.3 % of a frame the walls fill, a band on a body alone (a view with no room) 1.6 % of it
        if best is None or best_count * len(pts) / len(probe) < max(min_fraction * len(points), 0.02 * len(pts), 50):
            break
        n, d = best
        inl = np.flatnonzero(np.abs(pts @ n - d) < tol)
        # refine by least squares on the inliers and keep the largest connected piece of the patch
        c = pts[inl].mean(0)
        n = np.linalg.svd(pts[inl] - c, full_matrices=False)[2][2]
        d = float(n @ c)
        inl = np.flatnonzero(np.abs(pts @ n - d) < tol)
        spacing = float(np.median(cKDTree(pts[inl]).query(pts[inl], k=2)[0][:, 1])) if len(inl) > 2 else float(tol.min())
        inl = inl[_largest_cluster(pts[inl], max(4 * spacing, 0.02))]
        if robust_refit:
            n, d, inl = _tukey_plane(pts, tol, inl, n, d)
        same = same_surface(planes, n, d, float(np.median(tol[inl])))
        if same is not None:
            # the rest of a plane already found: a floor or wall cut in two by the person's shadow leaves its
            # smaller piece behind (a Kinect frame's floor beside the feet, 0.8 x 0.26 m); it is that plane's, and
            # taken for a new one it failed the extent test and ended the search before the side wall was found
            same["inliers"] = np.concatenate([same["inliers"], remaining[inl]])
            remaining = np.delete(remaining, inl)
            continue
        # a flat surface's inliers hug the plane within the measurement noise (median residual ~0.7 sigma); a
        # curved one (a torso's front seen by a depth camera, inside a noise-wide band) fills the band evenly, its
        # median residual half the band (a sensor-noise band took 58 % of a depth view's body for a "plane"
        # before this test); the median is not moved by the few points of a neighbouring surface
        flat = float(np.median(np.abs(pts[inl] @ n - d))) <= 0.3 * float(np.median(tol[inl]))
        extent, fill = _extent_and_fill(pts[inl], max(0.03, 3 * spacing)) if flat else (np.zeros(2), 0.0)
        # far from a depth camera its noise band is as thick as a chest is deep: a person's front in it spans
        # 0.3 m as flat as a wall does (a Kinect frame from 2.9 m), so a patch there must be wider than that
        wide = max(min_extent_m, 6.0 * float(np.median(tol[inl])))
        if not flat or extent.min() < wide or fill < 0.5:
            rejected += 1
            if flat and float(np.median(tol[inl])) > 0.03:
                # a band wider than 3 cm (a depth camera's beyond ~2 m) holds pieces of several surfaces (a table's
                # front, the floor before it): each may be a patch. A thinner flat band is one surface (a torso's
                # front in a view from 0.8 m: barred, a plane a few degrees off it was taken next)
                rejects.append({"normal": n, "offset": d})
            else:  # a curved band (through the person): its points hold no patch
                remaining = np.delete(remaining, inl)
            continue
        planes.append({"normal": n, "offset": d, "inliers": remaining[inl], "extent": extent.tolist(), "fill": fill})
        remaining = np.delete(remaining, inl)
    return planes


def _tukey_plane(pts: np.ndarray, tol: np.ndarray, inl: np.ndarray, n: np.ndarray, d: float, steps: int = 4
                 ) -> tuple[np.ndarray, float, np.ndarray]:
    """(normal, offset, inliers) of a patch's plane refitted on its own points, each weighted by Tukey's biweight
    of its residual in units of its tolerance (iteratively reweighted least squares). The plain least-squares
    fit over a noise-wide band leans towards whatever else the band holds: a Kinect frame's table top came out
    8-9 degrees tilted (the band held the table's edges), its median residual then too large for a plane. Only
    for a sensor's wide bands: on a scan's 8 mm band the plain fit is the plane already, and the reweighted one
    found a 'plane' in two shins side by side (a seated body: 2 % of its surface removed, the fit 2.5 -> 3.1 mm)."""
    for _ in range(steps):
        q = pts[inl]
        w = (1.0 - ((q @ n - d) / tol[inl]) ** 2).clip(0.0) ** 2
        if w.sum() <= 0:
            break
        c = (w[:, None] * q).sum(0) / w.sum()
        n = np.linalg.eigh(((q - c) * w[:, None]).T @ (q - c))[1][:, 0]
        d = float(n @ c)
        inl = inl[np.abs(pts[inl] @ n - d) < tol[inl]]
    return n, d, inl


def _extent_and_fill(patch: np.ndarray, cell: float) -> tuple[np.ndarray, float]:
    """(extent in its plane (m, m), fill) of a planar patch: its 2nd-98th percentile spans along its principal
    directions, and the fraction of its outline (the convex hull of its points, in cells of ``cell``) it
    occupies. A prop's face fills its outline, a plane that slices a body meets it along thin curves. The
    outline, not the bounding box: a face seen obliquely (a table's side, a trapezoid in the view) filled 0.49
    of its box and 0.64-0.68 of its outline; accepted faces of the same frames 0.79-1.1."""
    from scipy.spatial import ConvexHull

    centred = patch - patch.mean(0)
    proj = centred @ np.linalg.svd(centred, full_matrices=False)[2][:2].T
    extent = np.percentile(proj, 98, axis=0) - np.percentile(proj, 2, axis=0)
    occupied = len(np.unique(np.floor((proj - proj.min(0)) / cell).astype(np.int64), axis=0))
    try:
        outline = ConvexHull(proj).volume / cell**2
    except Exception:  # noqa: BLE001 - qhull on a degenerate (collinear) patch: no outline, no patch
        return extent, 0.0
    return extent, occupied / max(1.0, outline)


def same_surface(planes: list[dict], n: np.ndarray, d: float, tol: float, max_deg: float = 5.0) -> dict | None:
    """The plane of ``planes`` that (n, d) lies on (normals within ``max_deg``, offsets within ``tol``), or None."""
    for pl in planes:
        c = float(pl["normal"] @ n)
        if abs(c) > np.cos(np.radians(max_deg)) and abs(pl["offset"] - np.sign(c) * d) < tol:
            return pl
    return None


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
                    far_m: float = 0.3, depth_view: bool = False) -> tuple[np.ndarray, dict]:
    """Boolean mask of the person's points: large planes removed (floor, pedestal, chair, stool
    faces) with a margin, then every cluster smaller than ``keep_fraction`` of the largest and
    more than 10 cm from it (a prop's leftovers, a stray object). With oriented ``normals`` (a mesh
    scan), the flat bottom of a garment with legs below it is no support (:func:`_hem`): it joins the
    legs to the person while the clusters are found, then its own points go. ``tolerance_m``: the
    measurement noise to allow beyond the plane's own thickness, one for all or one a point (a depth
    sensor's, core.fitting.sensor.depth_noise_m). ``depth_view``: the planes refitted robustly
    (find_planes ``robust_refit``). Returns (mask, report)."""
    noise = np.broadcast_to(np.asarray(tolerance_m, dtype=np.float64), (len(points),))
    planes = _support_planes(points, noise, seed, depth_view)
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
        keep &= ~(_in_band(points, pl, noise) & _near(points, points[pl["inliers"]], 0.02))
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
        # strip beside a corner (a Kinect frame kept 9,000 such points 1.2-1.5 m behind the person). A cluster
        # that holds a prop's flat face goes wherever it is (a table's side 0.3 m from a hand)
        main = cKDTree(points[idx[labels == sizes.argmax()]])
        for c in range(len(sizes)):
            if c == sizes.argmax():
                continue
            members = idx[labels == c]
            gap = main.query(points[members], distance_upper_bound=max(far_m, 0.1))[0].min()
            big[c] = (gap < 0.1 or (big[c] and gap < far_m)) and not _flat_patch(points[members],
                                                                                  float(np.median(noise[members])))
        clusters = int((~big).sum())
        keep[idx[~big[labels]]] = False
    keep &= ~hem_points
    report = {"planes": [{"normal": pl["normal"].round(3).tolist(), "offset": round(float(pl["offset"]), 4),
                          "points": int(len(pl["inliers"])),
                          "extent_m": [round(e, 2) for e in pl["extent"]], "fill": round(pl["fill"], 2)}
                         for pl in planes],
              "removed_points": int((~keep).sum()), "removed_clusters": clusters, "garment_hems": len(hem_planes)}
    return keep, report


def _support_planes(points: np.ndarray, noise: np.ndarray, seed: int, depth_view: bool) -> list[dict]:
    """:func:`find_planes` as the supports are looked for: inliers within 8 mm plus the measurement ``noise``; a
    depth view's planes refitted robustly and holding 1 % of its points (a far table top held 1.3 %), a scan's 2 %."""
    return find_planes(points, seed=seed, threshold_m=0.008 + noise, robust_refit=depth_view,
                       min_fraction=0.01 if depth_view else 0.02)


def _in_band(points: np.ndarray, plane: dict, noise: np.ndarray) -> np.ndarray:
    """(N,) whether points lie in a support plane's removal band: the plane a finger's width thick (12 mm, what
    touches it - soles, a seat - loses a few mm) plus the measurement ``noise``."""
    return np.abs(points @ plane["normal"] - plane["offset"]) < 0.012 + noise


def _flat_patch(q: np.ndarray, noise_m: float) -> bool:
    """Whether a cluster holds a prop's flat face (:func:`find_planes` on the cluster alone: 30 % of its points
    on a plane within the measurement noise ``noise_m``, spanning 0.2 m both ways and filling its outline). No
    part of a person seen apart from the body (a hand, a foot) is that flat that wide; a table's side seen at a
    grazing angle is, and it held too few of a whole frame's points to be found among them."""
    if len(q) < 100:
        return False
    return bool(find_planes(q, threshold_m=0.008 + noise_m, min_extent_m=0.2, min_fraction=0.3, max_planes=1,
                            max_rejects=0, robust_refit=noise_m > 0))


def _near(points: np.ndarray, patch: np.ndarray, radius: float) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(patch).query(points, distance_upper_bound=radius)[0] < radius


def room_planes(points: np.ndarray, noise_m: np.ndarray, seed: int = 0) -> list[dict]:
    """The large planes of one depth frame (:func:`find_planes` as :func:`remove_supports` finds them in a depth
    view), each with its outline in its plane (``basis`` (2, 3) and a triangulation of its inliers' convex hull) and
    the fraction of the frame's points it held: the room of a fixed camera, to be taken out of its other frames
    (:func:`on_room`)."""
    from scipy.spatial import Delaunay

    planes = _support_planes(points, noise_m, seed, depth_view=True)
    out = []
    for pl in planes:
        q = points[pl["inliers"]]
        basis = np.linalg.svd(q - q.mean(0), full_matrices=False)[2][:2]
        try:
            hull = Delaunay(q @ basis.T)
        except Exception:  # noqa: BLE001 - qhull on a degenerate patch: no outline, no plane to remove
            continue
        out.append({"normal": pl["normal"], "offset": pl["offset"], "basis": basis, "hull": hull,
                    "fraction": len(q) / len(points)})
    return out


def on_room(points: np.ndarray, noise_m: np.ndarray, planes: list[dict], min_share: float = 0.05) -> np.ndarray:
    """(N,) whether a frame's points lie on the room's ``planes`` (:func:`room_planes`, from another frame of the
    same camera): within the plane's removal band (:func:`_in_band`) and inside its outline. A plane
    on which this frame has fewer than ``min_share`` of the points it held there is skipped (the camera moved: its
    band now slices whatever stands there)."""
    hit = np.zeros(len(points), dtype=bool)
    for pl in planes:
        idx = np.flatnonzero(_in_band(points, pl, noise_m))
        if not len(idx):
            continue
        inside = pl["hull"].find_simplex(points[idx] @ pl["basis"].T) >= 0
        if inside.sum() >= min_share * pl["fraction"] * len(points):
            hit[idx[inside]] = True
    return hit
