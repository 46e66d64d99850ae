"""Turning the scans people have into what the fit needs (docs/fit-a-scan.md, "Real scans").

Real scans are not the clean body samples the model was trained on. This module, bpy-free and
deterministic, does the steps before the optimisation:

* **Scale by human size** (:func:`detect_scale`): a person is 0.3-2.5 m across (a bust to a
  tall standing body). The factor is taken from metres, centimetres, millimetres, and the
  factor 100 of FBX files exported at 0.01 (a 1.8 m statue imported 0.018 units tall); a size
  that no factor explains is refused with the factor the user should give.
* **Mesh scans are sampled by area** (:func:`surface_samples`): a photogrammetry mesh's
  vertices crowd where the detail is, and a prop's large flat faces have almost none; closed
  meshes are flagged (they give inside and outside directly).
* **Depth-sensor clouds** (:func:`sensor_viewpoint`): points in camera coordinates (x right, y
  down, z forward, as PCD files and depth sensors write them) lie in front of the origin; the
  camera (a PCD ``VIEWPOINT`` or the origin) gives free space along every ray and the camera's up
  (-y) as the default up.
* **Props and floors** (:func:`remove_supports`): large planar patches (a floor, the faces of a
  pedestal, a box chair or a stool) are found by RANSAC and removed, then every point cluster
  detached from the largest one. A body has no flat patch of that size.
* **Free space** (:func:`free_space_points`): points known to be outside the person - along the
  camera rays in front of the observed points, or outside a closed scan - where the body's
  SDF must be positive: it keeps the body inside loose clothing and behind what the camera saw.
* **A view's silhouette** (:class:`ViewSilhouette`): where the camera looked and saw no person,
  nothing of the body may be: the rays through the image outside the observed silhouette are free
  too. Without it a body beside the observed points (a person seen from the side, fitted facing
  the camera) hides none of them and reads as a good fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import UserInputError
from .config import FitConfig

#: factor to metres -> name, in the order a tie is broken
SCALE_FACTORS: tuple[tuple[float, str], ...] = ((1.0, "m"), (0.01, "cm"), (0.001, "mm"), (100.0, "x100 (FBX 0.01)"))
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: a person's largest extent in metres: a head-and-shoulders bust (~0.3) to a tall body with raised arms
HUMAN_EXTENT_M = (0.3, 2.6)


@dataclass
class PreparedScan:
    points: np.ndarray  #: (N, 3) metres, the person's points (props removed), subsampled
    all_points: np.ndarray  #: (M, 3) metres, every valid input point (props removed)
    normals: np.ndarray | None
    scale_to_m: float
    units: str
    viewpoint: np.ndarray | None = None  #: camera centre in metres (depth views)
    up_hint: np.ndarray | None = None  #: a default up from the data (the camera's up)
    closed_mesh: tuple[np.ndarray, np.ndarray] | None = None  #: (vertices in metres, faces) of a closed scan
    info: dict = field(default_factory=dict)
    silhouette: ViewSilhouette | None = None  #: a depth view's observed silhouette (set by prepare_scan)


@dataclass
class ViewSilhouette:
    """Where a depth camera saw the person: the observed points projected through the camera
    (u = x/z, w = y/z in its axes) on a grid, closed by a disc of 5 cm (the notches that missed
    patches - dark hair or clothes, dropouts - leave at its edge), holes enclosed by the person
    filled, then grown by ``margin_m``. A ray through the image
    frame outside it met no person, so a body point on it is in free space. The frame is the
    observed directions' extent, made symmetric about the optical axis when the camera's axes are
    known (a camera's image is centred on its principal point): a person seen from the side,
    nearer one edge, still shows the empty half of the image."""

    camera: np.ndarray  #: (3,) centre, metres
    axes: np.ndarray  #: (3, 3) rows right, down, forward
    lo: np.ndarray  #: (2,) the frame's lower (u, w)
    cell: float  #: grid spacing in u, w
    mask: np.ndarray  #: (H, W) bool, the grown silhouette; H along w, W along u
    depth_range: tuple[float, float]  #: depths (along the optical axis) free samples are drawn in

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((N, 2) u, w; (N,) depth along the optical axis) of points in metres."""
        return _project(points, self.camera, self.axes)

    def classify(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((N,) in front of the camera and inside the frame; (N,) that, and on a ray that saw no
        person - outside the grown silhouette)."""
        uw, depth = self.project(points)
        ij = np.floor((uw - self.lo) / self.cell).astype(np.int64)
        h, w = self.mask.shape
        framed = (depth > 0) & (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
        empty = np.zeros(len(uw), dtype=bool)
        empty[framed] = ~self.mask[ij[framed, 1], ij[framed, 0]]
        return framed, empty

    def empty_fraction(self) -> float:
        return float(1.0 - self.mask.mean())

    def sample_free(self, count: int, rng: np.random.Generator, near_m: float = 0.1) -> np.ndarray:
        """(<= count, 3) points on empty rays, at depths around the person's, most of them near the
        silhouette (the chance falls off as exp(-distance / near_m) in the image, at the person's
        depth): where a wrong body would be - a hip in the gap between arm and trunk, a body beside
        the person - not in the empty corners of the frame."""
        from scipy import ndimage

        free_cells = np.argwhere(~self.mask)
        if not len(free_cells) or count <= 0:
            return np.zeros((0, 3))
        dist_m = ndimage.distance_transform_edt(~self.mask)[free_cells[:, 0], free_cells[:, 1]] * self.cell * \
            float(np.mean(self.depth_range))
        weight = np.exp(-dist_m / near_m)
        pick = free_cells[rng.choice(len(free_cells), count, p=weight / weight.sum())]
        uw = self.lo + (pick[:, ::-1] + rng.random((count, 2))) * self.cell
        depth = rng.uniform(*self.depth_range, size=count)
        rel = np.c_[uw * depth[:, None], depth]
        return self.camera + rel @ self.axes


def _project(points: np.ndarray, camera: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rel = (np.asarray(points, np.float64) - camera) @ axes.T
    depth = rel[:, 2]
    return rel[:, :2] / np.where(np.abs(depth) > 1e-9, depth, 1e-9)[:, None], depth


def view_silhouette(points: np.ndarray, camera: np.ndarray, axes: np.ndarray | None, margin_m: float = 0.03,
                    closing_m: float = 0.05, max_points: int = 60_000, seed: int = 0) -> ViewSilhouette:
    """The observed silhouette of a depth view (:class:`ViewSilhouette`). ``axes`` None: the
    optical axis is taken as the mean observed direction and the frame as their extent."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    centred = axes is not None
    if axes is None:
        fwd = (pts - camera).mean(0)
        fwd /= np.linalg.norm(fwd)
        helper = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        right = np.cross(helper, fwd)
        right /= np.linalg.norm(right)
        axes = np.stack([right, np.cross(fwd, right), fwd])
    camera, axes = np.asarray(camera, np.float64), np.asarray(axes, np.float64)
    uw, depth = _project(pts, camera, axes)
    ahead = depth > 0
    uw, depth = uw[ahead], depth[ahead]
    lo, hi = np.quantile(uw, 0.001, axis=0), np.quantile(uw, 0.999, axis=0)
    if centred:
        hi = np.maximum(np.abs(lo), np.abs(hi))
        lo = -hi
    sub = uw[:: max(1, len(uw) // 5000)]
    spacing = float(np.median(cKDTree(sub).query(sub, k=2)[0][:, 1])) * math.sqrt(len(sub) / len(uw))
    cell = max(2.0 * spacing, 1e-3)
    shape = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)[::-1]  # (H, W)
    ij = np.clip(np.floor((uw - lo) / cell).astype(int), 0, shape[::-1] - 1)
    mask = np.zeros(shape, dtype=bool)
    mask[ij[:, 1], ij[:, 0]] = True
    per_m = 1.0 / (float(np.median(depth)) * cell)  # cells per metre at the person's depth
    # a closing by a disc of closing_m (distance transforms: dilate, then erode) fills the notches
    # that holes at the silhouette's edge leave; the frame's edge is padded by replication so that
    # a person cut by it is not eaten into there
    r = closing_m * per_m
    pad = int(math.ceil(r)) + 2
    padded = np.pad(mask, pad, mode="edge")
    grown = ndimage.distance_transform_edt(~padded) <= r
    closed = ndimage.distance_transform_edt(grown) > r
    mask = closed[pad:-pad, pad:-pad] | mask
    mask = ndimage.binary_fill_holes(mask)  # holes the person encloses
    mask = ndimage.distance_transform_edt(~mask) <= margin_m * per_m
    d_lo, d_hi = np.quantile(depth, [0.01, 0.99])
    # free samples from just before the person to a whole body behind the surface seen
    return ViewSilhouette(camera, axes, lo, cell, mask, (max(0.1, float(d_lo) - 0.3), float(d_hi) + 1.0))


def robust_extent(points: np.ndarray) -> np.ndarray:
    """Per-axis extent of the 1-99 % range, a little padded (robust to a few outliers)."""
    lo, hi = np.percentile(points, [1, 99], axis=0)
    return (hi - lo) * 1.04


def detect_scale(points: np.ndarray, units: str = "auto") -> tuple[float, str]:
    """(factor to metres, its name): the given units, or the factor that makes the cloud a
    person's size. Raises a UserInputError naming the factor to apply when none does."""
    size = float(robust_extent(points).max())
    if units != "auto":
        if units not in UNIT_SCALE:
            try:
                factor = float(units)
            except ValueError:
                raise UserInputError(f"unknown units {units!r}; use auto, m, cm, mm or a factor to metres") from None
            if not factor > 0:
                raise UserInputError(f"the scale factor must be positive, got {units}")
            return factor, f"x{factor:g}"
        return UNIT_SCALE[units], units
    if size <= 0:
        raise UserInputError("the cloud has no extent (all points at one place)")
    lo, hi = HUMAN_EXTENT_M
    for factor, name in SCALE_FACTORS:
        if lo <= size * factor <= hi:
            return factor, name
    wanted = 1.7 / size
    factor, name = min(SCALE_FACTORS, key=lambda fn: abs(math.log(size * fn[0] / 1.7)))
    raise UserInputError(f"the scan is {size:.4g} units across, which no unit (m, cm, mm, x100) makes a person's "
                         f"size ({lo}-{hi} m); give the factor to metres, e.g. --units {wanted:.3g} for a 1.7 m body, "
                         f"or for a statue in {name} its size relative to a person (Statue Scale, --statue-scale "
                         f"{size * factor / 1.7:.2g})")


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0):
    """Area-uniform (points, normals) of a mesh scan and whether it is closed (watertight)."""
    import trimesh

    from ..training.sdf_samples import sample_surface

    faces = np.asarray(faces, dtype=np.int64)
    verts = np.asarray(vertices, dtype=np.float64)
    tri = verts[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    ok = np.isfinite(area) & (area > 0)
    if not ok.any():
        raise UserInputError("the mesh has no faces with an area")
    # closed or not is a property of every face: a marching-cubes scan has a few zero-area faces, and
    # leaving them out of the test opens holes in a watertight mesh (a closed skirt-and-floor scan
    # then lost its free space and a leg wandered out of the skirt)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    closed = bool(mesh.is_watertight) and bool(mesh.is_winding_consistent)
    faces = faces[ok]
    s = sample_surface(verts, faces, np.zeros((len(verts), 1)), count, np.random.default_rng(seed))
    normals = s["normals"]
    if closed and mesh.volume < 0:  # inward-facing winding: flip the sample normals
        normals = -normals
    return s["points"], normals, closed


def sensor_viewpoint(points: np.ndarray, viewpoint: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(camera centre, up) of a depth-sensor cloud, or (None, None) for any other cloud.

    A PCD ``VIEWPOINT`` is the camera. Without it a cloud is taken as sensor data when it lies in
    front of the origin along +z, within a camera's field of view (every point z > 0 and within
    60 degrees of the axis): the origin is the camera and -y its up (OpenCV/PCL camera axes)."""
    default = viewpoint is not None and np.allclose(np.asarray(viewpoint, dtype=np.float64)[:7], [0, 0, 0, 1, 0, 0, 0])
    if viewpoint is not None and not default:  # PCL writes the identity for every cloud: that one proves nothing
        vp = np.asarray(viewpoint, dtype=np.float64)
        # PCD's VIEWPOINT is a pose: translation (3) and a quaternion (w, x, y, z); the camera's up is -y in its frame
        return vp[:3], -_camera_axes(vp)[1]  # the camera's -y (its axes' rows: right, down, forward)
    z = points[:, 2]
    if len(points) == 0 or not (z > 0.05 * np.abs(points).max()).all():
        return None, None
    off_axis = np.linalg.norm(points[:, :2], axis=1) / z
    if np.quantile(off_axis, 0.99) > np.tan(np.radians(60)):
        return None, None
    return np.zeros(3), np.array([0.0, -1.0, 0.0])


def _plane_from(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        return None
    n = n / norm
    return n, float(n @ p[0])


def find_planes(points: np.ndarray, seed: int = 0, threshold_m: float = 0.008, min_extent_m: float = 0.3,
                min_fraction: float = 0.02, max_planes: int = 8, iterations: int = 300) -> list[dict]:
    """Large planar patches of a cloud (RANSAC, one plane at a time, inliers removed): each
    {normal, offset, inliers (indices), extent (m, m)}. A patch counts only if its inliers span
    ``min_extent_m`` in both directions of the plane after dropping stray inliers (the largest
    connected piece) and fill at least half of that extent: a floor, a table top, the faces of a
    box; never a body part, nor a plane slicing a body along thin curves."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    remaining = np.arange(len(points))
    planes: list[dict] = []
    for _ in range(max_planes):
        if len(remaining) < 100:
            break
        pts = points[remaining]
        best, best_count = None, 0
        # local triples (a seed and two of its 40 nearest neighbours) find a face of a box that
        # holds a few percent of the points, where uniform triples almost never do
        seeds = rng.integers(0, len(pts), size=iterations)
        nbrs = cKDTree(pts).query(pts[seeds], k=min(40, len(pts)))[1]
        picks = np.stack([seeds, *(nbrs[np.arange(iterations), rng.integers(1, nbrs.shape[1], iterations)]
                                   for _ in range(2))], axis=1)
        for tri in picks:
            plane = _plane_from(pts[tri])
            if plane is None:
                continue
            count = int((np.abs(pts @ plane[0] - plane[1]) < threshold_m).sum())
            if count > best_count:
                best, best_count = plane, count
        if best is None or best_count < max(min_fraction * len(points), 50):
            break
        n, d = best
        inl = np.flatnonzero(np.abs(pts @ n - d) < threshold_m)
        # refine by least squares on the inliers, then keep the largest connected piece of the patch
        c = pts[inl].mean(0)
        n = np.linalg.svd(pts[inl] - c, full_matrices=False)[2][2]
        d = float(n @ c)
        inl = np.flatnonzero(np.abs(pts @ n - d) < threshold_m)
        spacing = float(np.median(cKDTree(pts[inl]).query(pts[inl], k=2)[0][:, 1])) if len(inl) > 2 else threshold_m
        inl = inl[_largest_cluster(pts[inl], max(4 * spacing, 0.02))]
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
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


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
                    normals: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Boolean mask of the person's points: large planes removed (floor, pedestal, chair, stool
    faces) with a margin, then every cluster smaller than ``keep_fraction`` of the largest and
    more than 10 cm from it (a prop's leftovers, a stray object). With oriented ``normals`` (a mesh
    scan), the flat bottom of a garment with legs below it is no support (:func:`_hem`): it joins the
    legs to the person while the clusters are found, then its own points go. Returns (mask, report)."""
    planes = find_planes(points, seed=seed)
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
        keep &= ~((np.abs(points @ pl["normal"] - pl["offset"]) < 0.012) & _near(points, points[pl["inliers"]], 0.02))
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
        # view, a foot on the other side of a removed seat); only far ones are props or strays
        from scipy.spatial import cKDTree

        main = cKDTree(points[idx[labels == sizes.argmax()]])
        for c in np.flatnonzero(~big):
            if main.query(points[idx[labels == c]])[0].min() < 0.1:
                big[c] = True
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


def free_space_points(prep: PreparedScan, count: int, rng: np.random.Generator, margin_m: float = 0.01) -> np.ndarray:
    """(count, 3) points outside the person, at least ``margin_m`` from what was scanned.

    A depth view: points on the camera rays in front of observed points, most within 10 cm of
    them (where a body that is too big or too far forward would be), and twice as many on the
    rays outside its silhouette (:class:`ViewSilhouette`). A closed scan: its points
    pushed out along their normals, and for a whole body (over 1.2 m long) also points anywhere
    outside it, but never beyond a removed support plane (the floor side of a pedestal's top) nor
    for a partial scan, whose flat cut (a bust's base) is a cap, not the body's end."""
    pts = prep.all_points
    if prep.viewpoint is not None:
        i = rng.integers(0, len(pts), count)
        ray = pts[i] - prep.viewpoint
        length = np.linalg.norm(ray, axis=1, keepdims=True)
        back = margin_m + rng.exponential(0.05, size=(count, 1))
        t = np.clip(1.0 - back / np.maximum(length, 1e-6), 0.2, 1.0)
        free = prep.viewpoint + ray * t
        if prep.silhouette is not None:
            # and twice as many on the rays that saw no person (measured on the benchmark's third
            # view, a person seen from the side: as many again left the hip in the gap between arm
            # and trunk, 13 % of the visible body outside the silhouette; twice: 2.5 %, D_s2m 4.2 -> 1.8 mm)
            free = np.concatenate([free, prep.silhouette.sample_free(2 * count, rng)])
        return free
    if prep.closed_mesh is None or prep.normals is None:
        return np.zeros((0, 3))
    from scipy.spatial import cKDTree

    from ..training.sdf_samples import inside

    verts, faces = prep.closed_mesh
    j = rng.integers(0, len(prep.points), 2 * count)
    cand = [prep.points[j] + prep.normals[j] * rng.uniform(margin_m, 0.08, size=(2 * count, 1))]
    if float(robust_extent(pts).max()) > 1.2:
        lo, hi = pts.min(0) - 0.05, pts.max(0) + 0.05
        uni = rng.uniform(lo, hi, size=(4 * count, 3))
        centre = np.median(pts, axis=0)
        for pl in prep.info.get("planes", []):
            n, d = np.asarray(pl["normal"]), pl["offset"]
            side = np.sign(centre @ n - d)
            uni = uni[np.sign(uni @ n - d) == side]
        cand.append(uni)
    cand = np.concatenate(cand)
    ok = ~inside(cand, verts, faces)
    ok &= cKDTree(pts).query(cand)[0] > margin_m
    out = cand[ok]
    return out[rng.permutation(len(out))[:count]]


def prepare_scan(points: np.ndarray, normals: np.ndarray | None, cfg: FitConfig, faces: np.ndarray | None = None,
                 viewpoint: np.ndarray | None = None) -> PreparedScan:
    """The fit's view of a scan (core.fitting.scan_prep): finite points, scaled to metres by human size,
    mesh scans sampled by area, the camera of a depth view, floors and props removed,
    subsampled to ``cfg.max_points``. ``faces`` (F, 3) when ``points`` are a mesh's vertices."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise UserInputError(f"points must be (N, 3), got {pts.shape}")
    finite = np.isfinite(pts).all(1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape:
            raise UserInputError("normals must have the shape of the points")
        finite &= np.isfinite(normals).all(1)
    dropped = int((~finite).sum())
    if finite.sum() < 100:
        raise UserInputError(f"the cloud has {int(finite.sum())} valid points; at least 100 are needed")
    if not (math.isfinite(cfg.statue_scale) and 0.1 <= cfg.statue_scale <= 10.0):
        raise UserInputError(f"the statue scale must be between 0.1 and 10 (1: life size), got {cfg.statue_scale}")
    # a statue's units are found at life size (a 2.8 m statue 1.6 times life is a 1.75 m person)
    scale, units = detect_scale(pts[finite] / cfg.statue_scale, cfg.units)
    if cfg.statue_scale != 1.0:
        scale /= cfg.statue_scale
        units = f"{units}, statue x{cfg.statue_scale:g}"
    vertices = np.where(finite[:, None], pts, np.nan) * scale  # every input row, for the per-vertex residuals
    extent = np.sort(robust_extent(vertices[finite]))
    if extent[-1] < 0.15 or extent[-1] > 3.0:
        raise UserInputError(f"the cloud is {extent[-1]:.2f} m across in {units}; a body is 0.3-2.5 m. "
                             "Set the units (or a factor to metres) explicitly")
    if extent[0] < 0.01 * extent[-1]:
        raise UserInputError("the cloud is flat or degenerate (all points on a line or plane)")
    closed_mesh = None
    if faces is not None and len(faces):
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(pts):
            raise UserInputError("faces must be (F, 3) indices of the points")
        good = finite[faces].all(1)
        cloud, cloud_n, closed = surface_samples(np.nan_to_num(vertices), faces[good], max(2 * cfg.max_points, 20_000),
                                                 cfg.seed)
        closed_mesh = (np.nan_to_num(vertices), faces[good]) if closed and good.all() else None
    else:
        cloud, cloud_n = vertices[finite], None if normals is None else normals[finite]
    vp_given = None
    if viewpoint is not None:
        vp_given = np.asarray(viewpoint, dtype=np.float64).copy()
        vp_given[:3] *= scale
    cam, up_hint = (None, None) if cfg.viewpoint == "none" else sensor_viewpoint(cloud, vp_given)
    view_axes = None if cam is None else _camera_axes(vp_given)  # None: a bare x,y,z below has no orientation
    if cfg.viewpoint not in ("auto", "none"):
        try:
            cam = np.array([float(v) for v in cfg.viewpoint.split(",")]) * scale
            assert cam.shape == (3,)
        except (ValueError, AssertionError):
            raise UserInputError(f"viewpoint {cfg.viewpoint!r}: give auto, none or x,y,z") from None
        view_axes = None
    removal = {"planes": [], "removed_points": 0, "removed_clusters": 0, "garment_hems": 0}
    if cfg.remove_supports:
        keep, removal = remove_supports(cloud, cfg.seed, normals=cloud_n)
        if keep.sum() < 100:
            raise UserInputError("after removing the floor and props fewer than 100 points are left; "
                                 "turn off prop removal if the scan is only the person")
        cloud = cloud[keep]
        cloud_n = None if cloud_n is None else cloud_n[keep]
    rng = np.random.default_rng(cfg.seed)
    if len(cloud) > cfg.max_points:
        sel = rng.choice(len(cloud), cfg.max_points, replace=False)
        pts_s, nrm_s = cloud[sel], None if cloud_n is None else cloud_n[sel]
    else:
        pts_s, nrm_s = cloud, cloud_n
    if nrm_s is not None:
        nrm_s = nrm_s / np.linalg.norm(nrm_s, axis=1, keepdims=True).clip(1e-12)
    info = {"input_points": int(len(finite)), "dropped_nonfinite": dropped, "units": units, "scale_to_m": scale,
            "used_points": len(pts_s), "mesh_scan": faces is not None and len(faces) > 0,
            "closed_scan": closed_mesh is not None, "depth_view": cam is not None, "supports": removal}
    silhouette = None
    if cam is not None and cfg.silhouette:
        silhouette = view_silhouette(cloud, cam, view_axes, cfg.silhouette_margin_m, seed=cfg.seed)
        info["view_empty_fraction"] = silhouette.empty_fraction()
    return PreparedScan(points=pts_s, all_points=cloud, normals=nrm_s, scale_to_m=scale, units=units, viewpoint=cam,
                        up_hint=up_hint, closed_mesh=closed_mesh,
                        info={**info, "_vertices": vertices, "planes": removal["planes"]}, silhouette=silhouette)


def _camera_axes(viewpoint: np.ndarray | None) -> np.ndarray:
    """The camera's axes (rows right, down, forward) of a sensor-space cloud (the identity: its
    frame is the camera's) or of a PCD VIEWPOINT's quaternion (w, x, y, z)."""
    if viewpoint is None or len(viewpoint) < 7 or not np.abs(viewpoint[3:7]).sum() > 0:
        return np.eye(3)
    from scipy.spatial.transform import Rotation

    w, x, y, z = viewpoint[3:7]
    return Rotation.from_quat([x, y, z, w]).as_matrix().T


def up_candidates(points: np.ndarray, up_axis: str, up_hint: np.ndarray | None = None) -> list[np.ndarray]:
    """Up directions to try: the given axis; else the camera's up of a depth view; else both
    ways along the cloud's major axis, or along each principal axis when the cloud is compact
    (a bust or a crouch: its longest side need not be its height)."""
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    if up_axis != "auto":
        sign = -1.0 if up_axis.startswith("-") else 1.0
        key = up_axis.lstrip("+-")
        if key not in axes:
            raise UserInputError(f"unknown up axis {up_axis!r}; use auto, x, y, z, -x, -y or -z")
        return [sign * np.array(axes[key], dtype=np.float64)]
    if up_hint is not None:
        return [np.asarray(up_hint, dtype=np.float64) / np.linalg.norm(up_hint)]
    c = inliers(points)
    c = c - c.mean(0)
    _, sv, vt = np.linalg.svd(c[:: max(1, len(c) // 5000)], full_matrices=False)
    if sv[0] >= 1.5 * sv[1]:
        return [vt[0], -vt[0]]
    return [sign * vt[i] for i in range(3) for sign in (1.0, -1.0)]


def inliers(points: np.ndarray) -> np.ndarray:
    """Points inside the robust box (median +- 1.5 x the 5-95 % half-range): for statistics."""
    lo, hi = np.percentile(points, [5, 95], axis=0)
    mid, half = np.median(points, axis=0), (hi - lo) * 0.75 + 1e-6
    keep = (np.abs(points - mid) <= half).all(1)
    return points[keep] if keep.sum() >= 50 else points


def orientations(points: np.ndarray, up_axis: str, headings: int, up_hint: np.ndarray | None = None) -> list[np.ndarray]:
    """Root orientations (axis-angle) for every up candidate x ``headings`` turns about it."""
    from scipy.spatial.transform import Rotation

    out = []
    for up in up_candidates(points, up_axis, up_hint):
        r_up = _rotation_taking_z_to(up)
        for h in range(headings):
            r = r_up @ Rotation.from_rotvec([0, 0, 2 * math.pi * h / headings]).as_matrix()
            out.append(Rotation.from_matrix(r).as_rotvec())
    return out


def _rotation_taking_z_to(up: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, up)
    s, c = np.linalg.norm(axis), float(np.dot(z, up))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / s * math.atan2(s, c)).as_matrix()
