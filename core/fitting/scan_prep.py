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
* **Props and floors** (:mod:`.supports`): large planar patches (a floor, the faces of a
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
from .sensor import (
    camera_axes,
    depth_noise_m,
    drop_veil_points,
    drop_zero_returns,
    even_density,
    sensor_units,
    sensor_viewpoint,
    thin_cloud,
    thin_depth_view,
    up_from_planes,
)
from .supports import on_room, remove_supports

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
    from ..geometry import closed_and_consistent, face_areas, sample_surface, signed_volume

    faces = np.asarray(faces, dtype=np.int64)
    verts = np.asarray(vertices, dtype=np.float64)
    area = face_areas(verts, faces)
    ok = np.isfinite(area) & (area > 0)
    if not ok.any():
        raise UserInputError("the mesh has no faces with an area")
    # closed or not is a property of every face: a marching-cubes scan has a few zero-area faces, and
    # leaving them out of the test opens holes in a watertight mesh (a closed skirt-and-floor scan
    # then lost its free space and a leg wandered out of the skirt)
    closed = closed_and_consistent(faces, len(verts))
    inward = closed and signed_volume(verts, faces) < 0
    faces = faces[ok]
    s = sample_surface(verts, faces, np.zeros((len(verts), 1), dtype=np.float32), count, np.random.default_rng(seed))
    normals = -s["normals"] if inward else s["normals"]  # inward-facing winding: flip the sample normals
    return s["points"], normals, closed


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

    from ..geometry import inside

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
                 viewpoint: np.ndarray | None = None, room: list[dict] | None = None) -> PreparedScan:
    """The fit's view of a scan (core.fitting.scan_prep): finite points, scaled to metres by human size,
    mesh scans sampled by area, the camera of a depth view, floors and props removed,
    subsampled to ``cfg.max_points``. ``faces`` (F, 3) when ``points`` are a mesh's vertices. ``room``: a fixed
    depth camera's planes from its sequence (core.fitting.supports.room_planes, in metres): a depth view's points
    on them go first, and they count among the view's planes for its up."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise UserInputError(f"points must be (N, 3), got {pts.shape}")
    finite = np.isfinite(pts).all(1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape:
            raise UserInputError("normals must have the shape of the points")
        finite &= np.isfinite(normals).all(1)
    mesh_scan = faces is not None and len(faces) > 0
    if not mesh_scan:
        finite &= drop_zero_returns(np.nan_to_num(pts))  # a depth driver's pixels with no return
    dropped = int((~finite).sum())
    if finite.sum() < 100:
        raise UserInputError(f"the cloud has {int(finite.sum())} valid points; at least 100 are needed")
    if not (math.isfinite(cfg.statue_scale) and 0.1 <= cfg.statue_scale <= 10.0):
        raise UserInputError(f"the statue scale must be between 0.1 and 10 (1: life size), got {cfg.statue_scale}")
    # a depth sensor's frame (the room around the person) has its units from its depth, any other
    # scan from a person's size; a statue's units are found at life size (a 2.8 m statue 1.6 times
    # life is a 1.75 m person)
    sensor_cam = None
    if not mesh_scan and cfg.viewpoint == "auto":
        sensor_cam = sensor_viewpoint(pts[finite], viewpoint)[0]
    if sensor_cam is not None and cfg.units == "auto" and cfg.statue_scale == 1.0:
        scale, units = sensor_units(pts[finite], sensor_cam)
    else:
        scale, units = detect_scale(pts[finite] / cfg.statue_scale, cfg.units)
    if cfg.statue_scale != 1.0:
        scale /= cfg.statue_scale
        units = f"{units}, statue x{cfg.statue_scale:g}"
    vertices = np.where(finite[:, None], pts, np.nan) * scale  # every input row, for the per-vertex residuals
    extent = np.sort(robust_extent(vertices[finite]))
    if extent[-1] < 0.15 or (extent[-1] > 3.0 and sensor_cam is None):
        raise UserInputError(f"the cloud is {extent[-1]:.2f} m across in {units}; a body is 0.3-2.5 m. "
                             "Set the units (or a factor to metres) explicitly")
    if extent[0] < 0.01 * extent[-1]:
        raise UserInputError("the cloud is flat or degenerate (all points on a line or plane)")
    closed_mesh, voxel, evened = None, None, 0
    if mesh_scan:
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(pts):
            raise UserInputError("faces must be (F, 3) indices of the points")
        good = finite[faces].all(1)
        cloud, cloud_n, closed = surface_samples(np.nan_to_num(vertices), faces[good], max(2 * cfg.max_points, 20_000),
                                                 cfg.seed)
        closed_mesh = (np.nan_to_num(vertices), faces[good]) if closed and good.all() else None
    else:
        # bounded density before any neighbourhood is built (a Kinect frame, a dense photogrammetry cloud); a depth
        # view on a grid along its rays, so that its noisy far surfaces thin the same at any sensor resolution
        kept_n = None if normals is None else normals[finite]
        if sensor_cam is not None:
            cloud, cloud_n, voxel = thin_depth_view(vertices[finite], kept_n, sensor_cam * scale,
                                                    camera_axes(viewpoint), cfg.prep_points, seed=cfg.seed)
        else:
            cloud, cloud_n, voxel = thin_cloud(vertices[finite], kept_n, cfg.prep_points, cfg.seed)
        cloud, cloud_n, evened = even_density(cloud, cloud_n, cfg.seed)
    vp_given = None
    if viewpoint is not None:
        vp_given = np.asarray(viewpoint, dtype=np.float64).copy()
        vp_given[:3] *= scale
    cam, up_hint = (None, None) if cfg.viewpoint == "none" else sensor_viewpoint(cloud, vp_given)
    view_axes = None if cam is None else camera_axes(vp_given)  # None: a bare x,y,z below has no orientation
    if cfg.viewpoint not in ("auto", "none"):
        try:
            cam = np.array([float(v) for v in cfg.viewpoint.split(",")]) * scale
            assert cam.shape == (3,)
        except (ValueError, AssertionError):
            raise UserInputError(f"viewpoint {cfg.viewpoint!r}: give auto, none or x,y,z") from None
        view_axes = None
    removal = {"planes": [], "removed_points": 0, "removed_clusters": 0, "garment_hems": 0}
    if cfg.remove_supports:
        noise = depth_noise_m(cloud, cam) if cam is not None and not mesh_scan else 0.0
        known, on_walls = [], 0
        if room and cam is not None and not mesh_scan:
            on = on_room(cloud, noise, room)
            known = [{"normal": pl["normal"].round(3).tolist(), "offset": round(float(pl["offset"]), 4),
                      "points": int(pl["fraction"] * len(cloud)), "from": "the sequence"} for pl in room]
            on_walls = int(on.sum())
            cloud, noise = cloud[~on], noise[~on]
            cloud_n = None if cloud_n is None else cloud_n[~on]
            if len(cloud) < 100:
                raise UserInputError("after removing the room the sequence shows, fewer than 100 points of this "
                                     "frame are left: is the person in view? Fit another frame")
        keep, removal = remove_supports(cloud, cfg.seed, normals=cloud_n, tolerance_m=noise,
                                        depth_view=cam is not None and not mesh_scan)
        removal["planes"] = known + removal["planes"]
        removal["room_points"] = on_walls
        if keep.sum() < 100:
            raise UserInputError("after removing the floor and props fewer than 100 points are left; "
                                 "turn off prop removal if the scan is only the person")
        cloud = cloud[keep]
        cloud_n = None if cloud_n is None else cloud_n[keep]
    up_from = None
    if cam is not None and up_hint is not None:
        up_hint, up_from = up_from_planes(removal["planes"], up_hint)
    seen = cloud  # what the camera saw of the person, flying pixels and grazing flanks included: its silhouette
    veil = 0
    if cam is not None and not mesh_scan:
        keep = drop_veil_points(cloud, cam)
        veil = int((~keep).sum())
        cloud, cloud_n = cloud[keep], None if cloud_n is None else cloud_n[keep]
    rng = np.random.default_rng(cfg.seed)
    if len(cloud) > cfg.max_points:
        sel = rng.choice(len(cloud), cfg.max_points, replace=False)
        pts_s, nrm_s = cloud[sel], None if cloud_n is None else cloud_n[sel]
    else:
        pts_s, nrm_s = cloud, cloud_n
    if nrm_s is not None:
        nrm_s = nrm_s / np.linalg.norm(nrm_s, axis=1, keepdims=True).clip(1e-12)
    info = {"input_points": int(len(finite)), "dropped_nonfinite": dropped, "units": units, "scale_to_m": scale,
            "used_points": len(pts_s), "mesh_scan": mesh_scan,
            "units_from": "sensor depth" if sensor_cam is not None and cfg.units == "auto" and cfg.statue_scale == 1.0
            else ("given" if cfg.units != "auto" else "body size"),
            "thinned_voxel_m": None if voxel is None else round(voxel, 4), "evened_points": evened,
            "flying_pixels": veil, "up_from": up_from,
            "closed_scan": closed_mesh is not None, "depth_view": cam is not None, "supports": removal}
    silhouette = None
    if cam is not None and cfg.silhouette:
        silhouette = view_silhouette(seen, cam, view_axes, cfg.silhouette_margin_m, seed=cfg.seed)
        info["view_empty_fraction"] = silhouette.empty_fraction()
    return PreparedScan(points=pts_s, all_points=cloud, normals=nrm_s, scale_to_m=scale, units=units, viewpoint=cam,
                        up_hint=up_hint, closed_mesh=closed_mesh,
                        info={**info, "_vertices": vertices, "planes": removal["planes"]}, silhouette=silhouette)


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
