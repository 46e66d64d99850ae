"""``latenthuman fit SCAN|--markers FILE --out CODES.npz`` and ``latenthuman track DIR|--markers FILE [--shape CODES.npz]
--out MOTION.npz``."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from . import CommandError, add_threads_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="fit shape and pose codes to a scan or point cloud, or to mocap markers")
    p.add_argument("scan", nargs="?", help="PLY, OBJ (a mesh or points), PCD (a VIEWPOINT is used), NPY (N x 3, or N x 6 "
                                           "with normals) or a 16-bit depth PNG (millimetres; with --intrinsics or a "
                                           "JSON beside it)")
    p.add_argument("--markers", help="instead of a scan: optical mocap markers (a C3D file, an AMASS .npz with "
                                     "marker_data, or a (T, M, 3) .npy); the body's shape and skeleton from them alone")
    p.add_argument("--marker-units", default="auto", choices=("auto", "m", "cm", "mm"),
                   help="the markers' units (auto: metres unless they span more than a person)")
    p.add_argument("--out", required=True, help="code file (.npz) to write")
    p.add_argument("--checkpoint", help="model file (default: the shipped one)")
    p.add_argument("--units", default="auto",
                   help="auto (by a person's size: m, cm, mm or x100 for FBX files at 0.01), m, cm, mm, or a factor "
                        "to metres (e.g. 0.0254 for inches)")
    p.add_argument("--statue-scale", type=float, default=1.0,
                   help="a statue's size relative to a person (1.6: larger than life, its head 1.6 times a "
                        "person's); the body is fitted at life size and scaled back to the statue")
    p.add_argument("--up", default="auto", help="up axis of the scan: auto, x, y, z, -x, -y, -z "
                                                "(auto: -y for a depth-sensor cloud in camera coordinates)")
    p.add_argument("--viewpoint", default="auto",
                   help="camera of a one-view scan: auto (a PCD VIEWPOINT, or the origin of a cloud in camera "
                        "coordinates), none, or x,y,z in scan units")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"),
                   help="a depth image's camera (pixels); default: <image>.json or intrinsics.json beside it")
    p.add_argument("--depth-scale", type=float, default=0.001,
                   help="a depth image's metres per unit (default 0.001: millimetres)")
    p.add_argument("--keep-props", action="store_true",
                   help="do not look for floors, pedestals, chairs and stray objects (the scan is only the person)")
    p.add_argument("--no-normals", action="store_true", help="ignore the file's normals")
    p.add_argument("--pose-space", choices=("latent", "direct", "hybrid"), default="hybrid",
                   help="the pose prior with per-joint corrections (default), the prior's latent alone "
                        "(the paper) or 6D rotations directly (its Table 4 ablation)")
    p.add_argument("--person", type=int,
                   help="a person the model knows (a training identity, or one 'latenthuman finetune' added and "
                        "printed): their own shape and skeleton, held close; the pose is fitted")
    p.add_argument("--mesh", help="also write the fitted mesh here (.ply/.obj)")
    p.add_argument("--report", help="write the fit report (JSON) here")
    p.add_argument("--seed", type=int, default=0)
    add_threads_option(p)
    p.set_defaults(func=run_fit)
    t = sub.add_parser("track", help="track the pose through a folder of per-frame point clouds")
    t.add_argument("folder", nargs="?", help="folder of per-frame PLY/OBJ/PCD/NPY files or depth PNGs, in name order")
    t.add_argument("--markers", help="instead of a folder: optical mocap markers, a C3D file, an AMASS .npz with "
                                     "marker_data (or a (T, M, 3) .npy), tracked as skin-attached points (MoSh's model)")
    t.add_argument("--marker-units", default="auto", choices=("auto", "m", "cm", "mm"),
                   help="the markers' units (auto: metres unless they span more than a person)")
    t.add_argument("--shape", help="code file of the body (from 'latenthuman fit'); without it, a depth camera's "
                                   "frames fit it on their first frame, the room the sequence shows taken out, and "
                                   "markers fit it from the markers themselves")
    t.add_argument("--save-shape", help="without --shape: write the body fitted to the first frame (depth frames) or to "
                                        "the markers here (a code file)")
    t.add_argument("--out", required=True, help="AMASS-style motion .npz to write")
    t.add_argument("--checkpoint")
    t.add_argument("--fps", type=float, help="frame rate of the sequence (default: a marker file's own, else 30)")
    t.add_argument("--units", default="m", choices=("m", "cm", "mm"))
    t.add_argument("--pose-space", choices=("latent", "direct", "hybrid"), default="direct",
                   help="6D rotations per joint (default, measured best here), the pose-prior latent (the "
                        "paper's section 4.5) or the prior with per-joint corrections")
    t.add_argument("--smoothing", type=float, default=0.0, help="temporal smoothing 0..1 (default none)")
    t.add_argument("--solver", choices=("gauss_newton", "adam"), default="gauss_newton",
                   help="per-frame solver: Gauss-Newton on the direct pose (default) or Adam (the paper's; "
                        "always used for the latent and hybrid pose spaces)")
    add_threads_option(t)
    t.set_defaults(func=run_track)


def run_fit(args: argparse.Namespace) -> int:
    from ..core.fitting.config import FitConfig
    from ..core.fitting.fit import fit
    from ..core.io.codes import BodyCodes, save_codes
    from ..core.io.files import write_json
    from ..core.io.scans import read_scan
    from ..core.model.bundle import ModelBundle
    from .progress import bar, reporter

    check_fit_outputs(args.out, args.mesh)
    if (args.scan is None) == (args.markers is None):
        raise CommandError("give a scan or --markers FILE (one of them)")
    if args.markers:
        scan_only = [flag for flag, used in (("--units", args.units != "auto"), ("--intrinsics", args.intrinsics),
                                             ("--person", args.person is not None), ("--keep-props", args.keep_props),
                                             ("--statue-scale", args.statue_scale != 1.0)) if used]
        if scan_only:
            raise CommandError(f"{', '.join(scan_only)}: for scans; markers take --marker-units")
        return _fit_markers(args)
    intrinsics = None
    if args.intrinsics:
        from ..core.io.depth import Intrinsics

        intrinsics = Intrinsics(*args.intrinsics, depth_scale=args.depth_scale)
    scan = read_scan(args.scan, intrinsics)
    bundle = ModelBundle.load(args.checkpoint)
    cfg = FitConfig(units=args.units, up_axis=args.up, pose_space=args.pose_space, seed=args.seed, threads=args.threads,
                    viewpoint=args.viewpoint, remove_supports=not args.keep_props, statue_scale=args.statue_scale,
                    person=args.person)
    with bar(100, "fitting", unit="%") as pbar:
        res = fit(bundle, scan.points, None if args.no_normals else scan.normals, cfg,
                  reporter(pbar, percent=True, show_what=True), faces=scan.faces, viewpoint=scan.viewpoint)
    save_codes(args.out, BodyCodes.of(res, f"fit:{Path(args.scan).name}"))
    if args.mesh:
        write_mesh(args.mesh, res.mesh.vertices / res.scale_to_m, res.mesh.faces)
    r = res.report
    if args.report:
        write_json(args.report, r)
    print(fit_text(r) + f"; wrote {args.out}")
    return 0


MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".off")  #: what ``fit --mesh`` writes (trimesh's exporters)


def write_mesh(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A fitted body's mesh written atomically in the format its suffix names (trimesh's exporters)."""
    import trimesh

    from ..core.io.files import atomic_path

    with atomic_path(path, keep_suffix=True) as tmp:
        trimesh.Trimesh(vertices, faces, process=False).export(tmp)


def check_fit_outputs(out: str, mesh: str | None) -> None:
    """Refuse outputs the fit could not write, before it runs (nothing written): ``--out`` is a code
    file (.npz; a name like body.ply would get the codes under a mesh's name), ``--mesh`` a mesh format."""
    if Path(out).suffix.lower() != ".npz":
        raise CommandError(f"--out {out}: the fit writes a code file, which ends in .npz (the body's mesh: --mesh "
                           "BODY.ply)")
    if mesh and Path(mesh).suffix.lower() not in MESH_SUFFIXES:
        raise CommandError(f"--mesh {mesh}: write the body as {', '.join(MESH_SUFFIXES)}")


def fit_text(r: dict) -> str:
    """The fit report in a few lines: both distances, free space, plausibility, what was found."""
    lines = [f"scan -> body: median {r['d_s2m_median_m'] * 1000:.1f} mm, mean {r['d_s2m_m'] * 1000:.1f} mm, "
             f"90 % within {r['d_s2m_p90_m'] * 1000:.1f} mm ({r['used_points']} of {r['input_points']} points used, "
             f"{r['dropped_nonfinite']} non-finite dropped)"]
    if r.get("d_m2s_median_m") is not None:
        where = "visible to the camera" if r["depth_view"] else "inside the scan's extent"
        lines.append(f"body -> scan: median {r['d_m2s_median_m'] * 1000:.1f} mm, 90 % within "
                     f"{r['d_m2s_p90_m'] * 1000:.1f} mm (body vertices {where})")
    if "occluded_fraction" in r:
        lines.append(f"free space: the body hides {100 * r['occluded_fraction']:.1f} % of the observed points")
    if "outside_silhouette_fraction" in r:
        lines.append(f"silhouette: {100 * r['outside_silhouette_fraction']:.1f} % of the body the camera would see "
                     "is where it saw no person")
    if "outside_fraction" in r:
        lines.append(f"free space: {100 * r['outside_fraction']:.1f} % of the body is outside the closed scan")
    lines.append(f"plausibility: shape at {r['shape_radius_relative']:.2f} x the training bodies' radius, bones "
                 f"symmetric within {100 * r['bone_asymmetry']:.1f} % - "
                 + ("plausible" if r["plausible"] else "NOT plausible"))
    if r.get("person") is not None:
        lines.append(f"person {r['person']}: the surface moved {r['person_moved_mm']:.1f} mm (mean, rest pose) from "
                     f"their own shape ({r['person_shift_relative']:.2f} x the training bodies' radius)")
    found = [f"units {r['units']} (x{r['scale_to_m']:g} to metres)"]
    if r["depth_view"]:
        found.append("a depth view")
    if r["supports"]["planes"]:
        found.append(f"{len(r['supports']['planes'])} flat props ignored ({r['supports']['removed_points']} points)")
    lines.append("found: " + ", ".join(found) + f"; {r['seconds']:.1f} s")
    if r["poor_fit"]:
        lines.append("POOR FIT: " + "; ".join(r["poor_fit_reasons"]) + ". Check --units, --up and that the scan is one person")
    return "\n".join(lines)


def run_track(args: argparse.Namespace) -> int:
    from ..core.fitting.config import TrackConfig
    from ..core.fitting.scan_prep import UNIT_SCALE
    from ..core.fitting.track import depth_camera_config, prepare_frames, room_floor, sequence_room, track
    from ..core.io.amass import write_amass
    from ..core.io.codes import load_codes
    from ..core.io.scans import read_cloud_folder
    from ..core.model.bundle import ModelBundle
    from .progress import bar, reporter

    if (args.folder is None) == (args.markers is None):
        raise CommandError("give a folder of clouds or --markers FILE (one of them)")
    codes = load_codes(args.shape) if args.shape else None
    bundle = ModelBundle.load(args.checkpoint)
    if args.markers:
        return _track_markers(args, bundle, codes)
    # a depth camera's frames (organised PCDs, depth PNGs: the room around the person) become the person's points,
    # in metres from their depth; other clouds are in --units
    raw = read_cloud_folder(args.folder)
    room = sequence_room(raw)
    if codes is None:
        codes = _fit_first_frame(args, bundle, raw, room)
    clouds, depth = prepare_frames(raw, room=room)
    sensor = set(depth)
    frames = [None if c is None else c if i in sensor else c * UNIT_SCALE[args.units] for i, c in enumerate(clouds)]
    with bar(len(frames), "tracking", unit="frame") as pbar:
        progress = reporter(pbar)

        fields = {"pose_space": args.pose_space, "smoothing": args.smoothing, "threads": args.threads,
                  "solver": args.solver}
        res = track(bundle, frames, codes.shape_code, codes.joints,
                    depth_camera_config(**fields) if sensor else TrackConfig(**fields),
                    init_theta=codes.theta, init_root=codes.root, progress=progress,
                    floor=room_floor(room) if sensor else None)
    write_amass(args.out, res.theta, res.root, args.fps or 30.0, residual_m=res.residual_m.astype(np.float32),
                skipped=np.asarray(res.skipped, dtype=np.int32))
    skipped = f", frames carried from their neighbours (too few points) {res.skipped}" if res.skipped else ""
    sensor_note = f" ({len(sensor)} depth-camera frames: the room removed)" if sensor else ""
    print(f"tracked {len(frames)} frames{sensor_note} at {res.fps:.2f} frames/s, mean residual "
          f"{np.nanmean(res.residual_m) * 1000:.2f} mm{skipped}; wrote {args.out}")
    return 0


def _fit_first_frame(args: argparse.Namespace, bundle, clouds: list, room: list):
    """The body of a depth camera's sequence: Fit to Scan on its first frame with points, the sequence's room taken
    out (core.fitting.track.sequence_room); its verdict printed, its codes written to --save-shape if given."""
    from ..core.fitting.config import FitConfig
    from ..core.fitting.fit import fit
    from ..core.fitting.track import is_sensor_frame
    from ..core.io.codes import BodyCodes, save_codes
    from .progress import bar, reporter

    first = next((i for i, c in enumerate(clouds) if c is not None and is_sensor_frame(c)), None)
    if first is None:
        raise CommandError("without --shape the folder must hold a depth camera's frames (organised PCDs or depth "
                           "images); for other clouds fit one with 'latenthuman fit' and give --shape")
    with bar(100, f"fitting frame {first}", unit="%") as pbar:
        res = fit(bundle, clouds[first], None, FitConfig(threads=args.threads, seed=0),
                  reporter(pbar, percent=True, show_what=True), room=room)
    r = res.report
    verdict = ("POOR: " + "; ".join(r["poor_fit_reasons"])) if r["poor_fit"] else "not flagged poor"
    print(f"fitted the body to frame {first}: scan to body {1000 * r['d_s2m_median_m']:.1f} mm, body to scan "
          f"{1000 * (r.get('d_m2s_median_m') or float('nan')):.1f} mm (medians), {verdict}")
    codes = BodyCodes.of(res, f"fit:frame {first} of {Path(args.folder).name}")
    if args.save_shape:
        save_codes(args.save_shape, codes)
    return codes


def _track_markers(args: argparse.Namespace, bundle, codes) -> int:
    from ..core.fitting.markers import MarkerConfig, track_markers
    from ..core.io.amass import write_amass
    from ..core.io.markers import read_markers
    from .progress import bar, reporter

    data = read_markers(args.markers, args.marker_units)
    if codes is None:
        codes, _ = _marker_body(args, bundle, data)
        if args.save_shape:
            from ..core.io.codes import save_codes

            save_codes(args.save_shape, codes)
    with bar(len(data.markers), "tracking markers", unit="frame") as pbar:
        res = track_markers(bundle, data.markers, codes.shape_code, codes.joints, MarkerConfig(threads=args.threads),
                            progress=reporter(pbar))
    write_amass(args.out, res.theta, res.root, args.fps or data.fps, residual_m=res.residual_m.astype(np.float32),
                skipped=np.asarray(res.skipped, dtype=np.int32), marker_offsets_m=res.offsets_m.astype(np.float32))
    skipped = f"; {len(res.skipped)} frames with too few markers carried from their neighbours: {res.skipped}" \
        if res.skipped else ""
    print(f"tracked {len(res.theta)} frames of {data.markers.shape[1]} markers ({data.units}) at {res.fps:.2f} "
          f"frames/s; markers {1000 * np.nanmedian(res.residual_m):.1f} mm from the body's attachments (median), "
          f"{1000 * np.nanmedian(res.surface_m):.1f} mm off their own distance from the skin{skipped}; wrote {args.out}")
    return 0


def _marker_body(args: argparse.Namespace, bundle, data):
    """The body of a marker capture fitted from its markers alone (core.fitting.marker_body), its verdict printed:
    (its codes, the MarkerBody)."""
    from ..core.fitting.marker_body import fit_marker_body
    from ..core.fitting.markers import MarkerConfig
    from ..core.io.codes import BodyCodes
    from .progress import bar, reporter

    cfg = MarkerConfig(threads=args.threads)
    with bar(100, "fitting the body to the markers", unit="%") as pbar:
        body = fit_marker_body(bundle, data.markers, cfg, reporter(pbar, percent=True, show_what=True))
    print(body.describe(cfg.offset_m, cfg.poor_body_m, data.markers.shape[1], len(data.markers), data.units,
                        "--marker-units"))
    return BodyCodes.of(body, f"markers:{Path(args.markers).name}"), body


def _fit_markers(args: argparse.Namespace) -> int:
    """``latenthuman fit --markers FILE --out CODES.npz``: the body's shape and skeleton from the markers."""
    from ..core.io.codes import save_codes
    from ..core.io.files import write_json
    from ..core.io.markers import read_markers
    from ..core.model.bundle import ModelBundle

    data = read_markers(args.markers, args.marker_units)
    bundle = ModelBundle.load(args.checkpoint)
    codes, body = _marker_body(args, bundle, data)
    save_codes(args.out, codes)
    if args.mesh:
        from ..core.model.extract import extract

        mesh = extract(bundle.sdf, codes.shape_code, codes.joints, codes.theta, codes.root)
        write_mesh(args.mesh, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    if args.report:
        write_json(args.report, {**body.report(), "markers": int(data.markers.shape[1]),
                                 "frames": int(len(data.markers)), "units": data.units})
    print(f"wrote {args.out}")
    return 0
