"""Retarget mocap strokes onto the sim humanoid: the motion library.

    python -m pipeline.mocap.retarget --clips DIR --segments DIR --out DIR [--map map.json] [--fps 30]

(defaults: --segments DATA/segments, --clips DATA/segments/clips, --out DATA/motions)

``run`` reads the clips and their segments, retargets them (``clip.retarget_clips``: in
one process the strokes of every clip in one lockstep batch; with ``--jobs N`` each
clip's strokes dealt to N processes, ``clip.retarget_clip``) and writes the motions at
the source rate and the training rate, the manifests, the quality report and the
contact sheets.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from pathlib import Path

from core.cli import EXIT_USAGE, exit_code
from core.log import progress, setup_logging
from core.paths import stage_dir
from core.safe_paths import distinct_names, inside
from data_schemas import base, mocap_clip, motion_library, reference_motion, segments as segments_schema
from pipeline.mocap.retarget import clusters, maps
from pipeline.mocap.retarget.clip import retarget_clip, retarget_clips
from pipeline.mocap.retarget.config import SOLVES, TRAIN_FPS, RetargetConfig, RetargetError
from pipeline.mocap.retarget.contact_sheet import contact_sheet
from pipeline.mocap.retarget.export import write_humanoid_bvh
from pipeline.mocap.retarget.library import fps_tag, write_library, write_motion
from pipeline.mocap.retarget.maps import MapError
from pipeline.mocap.retarget.quality import clip_report, format_report
from pipeline.mocap.retarget.sim_humanoid import SimHumanoid

log = logging.getLogger(__name__)


def _read_artifacts(folder: Path, schema: str) -> tuple[list[base.Artifact], list[str]]:
    """The artifacts of one schema in a folder, and one-line errors for bad files."""
    found, errors = [], []
    for path in sorted(folder.glob("*.json")):
        try:
            head = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            errors.append(f"{path}: not valid JSON ({exc})")
            continue
        if not isinstance(head, dict) or head.get("schema") != schema:
            log.debug("%s: not a %s artifact, skipped", path, schema)
            continue
        try:
            found.append(base.load(path, schema))
        except base.SchemaError as exc:
            errors.append(str(exc))
    return found, errors


def _pick_clips(clips: list[base.Artifact], prefer: str) -> list[base.Artifact]:
    """One clip per take: a take ingested from both its BVH and its C3D keeps ``prefer``."""
    by_name: dict[str, list] = {}
    for clip in clips:
        by_name.setdefault(clip.meta["clip"], []).append(clip)
    keep = []
    for name, group in sorted(by_name.items()):
        if len(group) > 1 and prefer != "all":
            chosen = [c for c in group if c.meta["source_format"] == prefer] or group[:1]
            log.info("clip %s: %d captures, retargeting the %s one", name, len(group), chosen[0].meta["source_format"])
            group = chosen[:1]
        keep += group
    return keep


def _segments_for(clip: base.Artifact, segs: list[base.Artifact]) -> base.Artifact | None:
    """The segments cut from this clip: matched by the clip JSON's hash, else by clip name."""
    digest = base.sha256_file(clip.path)
    exact = [s for s in segs if s.meta.get("clip_sha256") == digest]
    if exact:
        return exact[0]
    named = [s for s in segs if s.meta["clip"] == clip.meta["clip"] and "clip_sha256" not in s.meta]
    named = named or [s for s in segs if s.meta["clip"] == clip.meta["clip"]]
    return named[0] if len(named) == 1 else None


_WORKER_SIM: SimHumanoid | None = None


def _solve(task, sim: SimHumanoid | None = None):
    """One clip's IK (in this process or a worker): (motions, targets, source, seconds), or
    the one-line problem."""
    global _WORKER_SIM
    path, seg_list, cfg, user_map, stem, static = task
    if sim is None:
        _WORKER_SIM = _WORKER_SIM or SimHumanoid()
        sim = _WORKER_SIM
    t0 = time.perf_counter()
    try:
        motions, tg, src = retarget_clip(mocap_clip.load(path), seg_list, cfg, user_map, sim, stem=stem,
                                         static=mocap_clip.load(static) if static else None)
    except (RetargetError, MapError, base.SchemaError) as exc:
        return str(exc)
    return motions, tg, src, time.perf_counter() - t0


def _solve_together(tasks: list, sim: SimHumanoid):
    """Every clip in this process, the strokes of all of them in one lockstep batch
    (``clip.retarget_clips``): results in task order, as ``_solve`` gives them; each clip's
    seconds are its share of the whole by solved frames."""
    t0 = time.perf_counter()
    problems = (RetargetError, MapError, base.SchemaError)
    results, loaded = {}, []
    for k, (path, seg_list, cfg, user_map, stem, static) in enumerate(tasks):
        try:
            loaded.append((k, mocap_clip.load(path), seg_list, user_map, stem,
                           mocap_clip.load(static) if static else None))
        except problems as exc:
            results[k] = str(exc)
    if loaded:
        solved = retarget_clips([(clip, segs) for _, clip, segs, *_ in loaded], tasks[0][2],
                                [m for _, _, _, m, _, _ in loaded], sim, stems=[s for *_, s, _ in loaded],
                                statics=[st for *_, st in loaded], problems=problems)
        for (k, *_), result in zip(loaded, solved):
            results[k] = result
    seconds = time.perf_counter() - t0
    frames = {k: sum(m.quality["n_frames"] for m in r[0]) for k, r in results.items() if not isinstance(r, str)}
    total = max(1, sum(frames.values()))
    for k in range(len(tasks)):
        r = results[k]
        yield r if isinstance(r, str) else (*r, seconds * frames[k] / total)


def _solve_all(tasks: list, jobs: int, sim: SimHumanoid):
    """Results in task order; ``jobs`` > 1 solves in that many processes, each clip's strokes
    dealt round-robin into up to ``jobs`` shares (every stroke is solved from its own cold
    start and lead-in, so a stroke solved in another process is the same motion; one long
    capture uses every process too)."""
    shares = [max(1, min(jobs, len(t[1]))) for t in tasks]
    if jobs <= 1 or sum(shares) <= 1:
        yield from _solve_together(tasks, sim)
        return
    from concurrent.futures import ProcessPoolExecutor

    parts = [(path, segs[k::n], cfg, user_map, stem, static)
             for (path, segs, cfg, user_map, stem, static), n in zip(tasks, shares) for k in range(n)]
    with ProcessPoolExecutor(max_workers=min(jobs, len(parts))) as pool:
        results = iter(progress(pool.map(_solve, parts), desc="retarget", unit="share", total=len(parts)))
        for n in shares:
            yield _merge([next(results) for _ in range(n)])


def _merge(results: list):
    """One clip's result from its shares (share k holds strokes k, k + n, ...): the first
    problem if any share had one, else the motions in stroke order and the seconds summed."""
    problems = [r for r in results if isinstance(r, str)]
    if problems:
        return problems[0]
    n = len(results)
    total = sum(len(r[0]) for r in results)
    motions = [results[i % n][0][i // n] for i in range(total)]
    return motions, results[0][1], results[0][2], sum(r[3] for r in results)


STATIC_NAME = re.compile(r"(^|[^a-z])(static|cal|calib|calibration)([^a-z]|$)", re.IGNORECASE)


def _cluster_set(clip: base.Artifact) -> set:
    """The CAST clusters a C3D clip's marker names form (none for a BVH clip)."""
    if clip.meta["source_format"] != "c3d":
        return set()
    return set(clusters.find_clusters({n.split(":")[-1].upper(): 0 for n in clip.meta["marker_names"]}))


def _static_for(clip: base.Artifact, statics: list[tuple[base.Artifact, set]]) -> base.Artifact | None:
    """A C3D trial's static calibration trial among this run's clips: a C3D clip named
    ``*static*`` / ``*cal*`` (``statics``: those clips and their cluster sets) with a CAST
    cluster of the trial's; of several, the one whose name shares the longest start with
    the trial's (``sub01_static`` for ``sub01_drive``)."""
    if clip.meta["source_format"] != "c3d" or STATIC_NAME.search(clip.meta["clip"]):
        return None
    own = _cluster_set(clip)
    candidates = [(-len(os.path.commonprefix([clip.meta["clip"].lower(), other.meta["clip"].lower()])),
                   other.meta["clip"], other) for other, theirs in statics if other is not clip and own & theirs]
    return min(candidates, key=lambda c: c[:2])[2] if candidates else None


def _whole_segment(clip: base.Artifact) -> dict:
    """The whole clip as one segment (whole-clip retargeting: any motion, not only strokes)."""
    n = int(clip.meta["n_frames"])
    return {"index": 0, "skill": "whole", "skill_index": -1, "start": 0.0, "end": (n - 1) / clip.meta["fps"],
            "start_frame": 0, "end_frame": n - 1, "label_source": "whole", "confidence": 1.0, "contact": None}


def run(clips_dir, segments_dir, out_dir, user_map: dict | None = None, cfg: RetargetConfig | None = None,
        sheets: bool = True, prefer: str = "bvh", whole: str = "none", export_bvh: bool = False,
        jobs: int = 1) -> dict:
    """``whole``: "no-strokes" retargets every clip without strokes as one motion, "all" every
    clip; those go to OUT/whole/<clip>.bvh (a BVH of the humanoid, see export.py), not into
    the motion library (it holds skills). ``export_bvh``: every stroke motion as a BVH too."""
    """Retarget every clip that has segments; write motions, manifests and the quality report.

    Returns {"report": per-clip quality, "errors": [one line per failed file], "libraries": paths}."""
    cfg = cfg or RetargetConfig()
    clips_dir, segments_dir, out_dir = Path(clips_dir), Path(segments_dir), Path(out_dir)
    clips, errors = _read_artifacts(clips_dir, mocap_clip.SCHEMA.name)
    segs, seg_errors = _read_artifacts(segments_dir, segments_schema.SCHEMA.name)
    errors += seg_errors
    read_errors = list(errors)
    sim = SimHumanoid()
    libraries: dict[Path, list] = {}
    report: dict = {}
    no_strokes, written = [], []
    picked = _pick_clips(clips, prefer)
    stems = dict(zip((id(c) for c in picked), distinct_names([f"{c.meta['clip']}.x" for c in picked])))
    plan = []     # (clip, stem, segments to solve, their segments artifact or None for a whole clip)
    for clip in picked:
        name = clip.meta["clip"]
        stem = stems[id(clip)]      # the clip name comes from data: a safe, distinct file name
        seg_art = _segments_for(clip, segs)
        stroke_less = seg_art is None or not seg_art.meta["segments"]
        if whole == "all" or (whole == "no-strokes" and stroke_less):
            plan.append((clip, stem, [_whole_segment(clip)], None))
        elif seg_art is None:
            log.warning("clip %s (%s): no segments in %s, skipped", name, clip.path.name, segments_dir)
            no_strokes.append(name)
        elif not seg_art.meta["segments"]:
            log.info("clip %s: no strokes, nothing to retarget (--whole no-strokes retargets it whole)", name)
            no_strokes.append(name)
        elif seg_art.meta["n_frames"] != clip.meta["n_frames"] or abs(seg_art.meta["fps"] - clip.meta["fps"]) > 1e-6:
            errors.append(f"{seg_art.path}: segments are for {seg_art.meta['n_frames']} frames at "
                          f"{seg_art.meta['fps']} fps, clip {name!r} has {clip.meta['n_frames']} at {clip.meta['fps']}")
        else:
            plan.append((clip, stem, seg_art.meta["segments"], seg_art))
    static_clips = [(c, _cluster_set(c)) for c in clips
                    if c.meta["source_format"] == "c3d" and STATIC_NAME.search(c.meta["clip"])]
    statics = {id(clip): _static_for(clip, static_clips) for clip, *_ in plan}
    tasks = [(str(clip.path), seg_list, cfg, maps.map_for(user_map, clip.meta["clip"],
                                                          [r.get("path", "") for r in clip.inputs] + [str(clip.path)]),
              stem, str(statics[id(clip)].path) if statics[id(clip)] else None) for clip, stem, seg_list, _ in plan]
    for (clip, stem, seg_list, seg_art), result in zip(plan, _solve_all(tasks, jobs, sim)):
        name = clip.meta["clip"]
        if isinstance(result, str):
            errors.append(f"{clip.path}: {result}")
            continue
        motions, tg, src, seconds = result
        if seg_art is None:    # a whole clip: exported, scored, not a skill motion
            target = write_humanoid_bvh(inside(out_dir, "whole", f"{stem}.bvh"), sim, motions[0].source, src.fps)
            written.append(target)
            report[name] = {**clip_report(motions, tg, src, seconds), "whole": str(target)}
        else:
            inputs = [base.input_record(clip.path), base.input_record(seg_art.path)]
            if statics[id(clip)] is not None and "static trial" in src.map_name:
                inputs.append(base.input_record(statics[id(clip)].path))
            common = {"source_fps": src.fps, "source_format": clip.meta["source_format"],
                      "source_map": src.map_name, "scale": tg.scale}
            if src.joints:
                common["source_joints"] = src.joints
            outputs = ((src.fps, "source", out_dir / f"source_{fps_tag(src.fps)}", "none (solved at this rate)"),
                       (cfg.train_fps, "train", out_dir, f"from {src.fps:g} Hz: root position, joint angles and "
                        "velocities linear, root quaternion slerp, body poses by FK"))
            for motion in motions:
                for fps, which, folder, how in outputs:
                    extra = {"clip": name, "meta": {**common, "resampling": how}}
                    entry = write_motion(folder / "motions", motion, getattr(motion, which), fps, sim, extra, inputs)
                    written.append(inside(folder, "motions", entry["file"]))
                    entry["file"] = f"motions/{entry['file']}"
                    libraries.setdefault(folder, []).append((fps, entry))
                if export_bvh:
                    written.append(write_humanoid_bvh(inside(out_dir, "bvh", f"{motion.name}.bvh"), sim,
                                                      motion.source, src.fps))
            report[name] = clip_report(motions, tg, src, seconds)
        if sheets and motions:
            try:
                contact_sheet(inside(out_dir, "quality", f"{stem}.png"), sim, tg, motions)
            except Exception as exc:  # a picture must never sink the stage
                log.warning("clip %s: contact sheet failed (%s)", name, exc)
    paths = []
    for folder, items in libraries.items():
        fps_set = {fps for fps, _ in items}
        if len(fps_set) > 1:   # cannot happen: one folder per rate
            raise AssertionError(f"{folder}: mixed frame rates {fps_set}")
        paths.append(str(write_library(folder, [e for _, e in items], items[0][0])))
    stale = _remove_stale(out_dir, set(libraries), set(written))
    text = json.dumps({"clips": report, "errors": errors, "no_strokes": no_strokes}, indent=1) + "\n"
    base.atomic_write_bytes(out_dir / "quality" / "retarget_quality.json", text.encode())
    manifest = {"schema": "retarget_manifest", "schema_version": 1, "code_version": base.code_version(),
                "clips": str(clips_dir), "segments": str(segments_dir), "libraries": paths,
                "motions": [str(Path(p).resolve().relative_to(out_dir.resolve())) for p in written],
                "no_strokes": no_strokes, "errors": errors, "stale_removed": stale}
    base.atomic_write_bytes(out_dir / "retarget_manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())
    return {"report": report, "errors": errors, "libraries": paths, "no_strokes": no_strokes,
            "inputs": len(picked) + len(read_errors), "stale_removed": stale}


def _remove_stale(out_dir: Path, folders: set, written: set) -> list[str]:
    """Delete the motions and libraries an earlier run left in ``out_dir`` (and its
    source_<rate>/ folders): the outputs of one run are exactly that run's."""
    removed = []
    out_dir = out_dir.resolve()
    keep = {p.resolve() for p in written}
    for sub in ("whole", "bvh"):      # exports: BVH files only this stage writes there
        for p in sorted((out_dir / sub).glob("*.bvh")):
            if p.resolve() not in keep:
                p.unlink()
                removed.append(str(p.relative_to(out_dir)))
    candidates = [out_dir, *sorted(p for p in out_dir.glob("source_*") if p.is_dir())]
    for folder in candidates:
        for p in sorted((folder / "motions").glob("*.json")):
            if p.resolve() not in keep and _schema_of(p) == reference_motion.SCHEMA.name:
                for q in (p, p.with_suffix(".npz")):
                    if q.is_file():
                        q.unlink()
                removed.append(str(p.relative_to(out_dir)))
        lib = folder / "motion_library.json"
        if folder.resolve() not in {Path(f).resolve() for f in folders} and lib.is_file() \
                and _schema_of(lib) == motion_library.SCHEMA.name:
            lib.unlink()
            removed.append(str(lib.relative_to(out_dir)))
    return removed


def _schema_of(path: Path) -> str | None:
    try:
        head = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return head.get("schema") if isinstance(head, dict) else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.mocap.retarget", description=__doc__.split("\n\n")[0])
    ap.add_argument("--segments", help="folder of segments artifacts (default: the data root's segments/)")
    ap.add_argument("--clips", help="folder of mocap_clip artifacts (default: SEGMENTS/clips, where the "
                                    "segment stage ingests raw captures)")
    ap.add_argument("--out", help="output folder: motion library, quality report (default: the data root's motions/)")
    ap.add_argument("--map", action="append", default=[], metavar="[PATTERN=]FILE",
                    help="user map JSON (see pipeline/mocap/retarget/maps.py) for every clip, or with PATTERN= "
                         "for the clips whose name or capture file matches the glob; repeatable, the first "
                         "match wins; default: built-in by names, else automatic (aliases, topology)")
    ap.add_argument("--fps", type=float, default=TRAIN_FPS, help="training rate to resample to (default 30)")
    ap.add_argument("--iterations", type=int, default=RetargetConfig.iterations, help="IK iterations per frame")
    ap.add_argument("--no-sheet", action="store_true", help="skip the contact sheet PNGs")
    ap.add_argument("--prefer", choices=["bvh", "c3d", "all"], default="bvh",
                    help="a take ingested from both a BVH and a C3D: retarget this one (default bvh)")
    ap.add_argument("--whole", choices=["none", "no-strokes", "all"], default="none",
                    help="retarget whole clips (any motion) to WHOLE/<clip>.bvh: those without strokes, or all")
    ap.add_argument("--export-bvh", action="store_true", help="also write every stroke motion as OUT/bvh/<name>.bvh")
    ap.add_argument("--jobs", type=int, default=1, help="processes to solve in, each clip's strokes dealt among "
                    "them (the same motions as one process; default 1)")
    ap.add_argument("--body-scale", choices=["legs", "chains", "height", "segments", "rest"],
                    default=RetargetConfig.body_scale, help="how the capture is scaled for the IK targets and the "
                    "error against it: one uniform scale from the legs (default), each segment to the humanoid's "
                    "length (chains), or a whole-body uniform one (height, segments, rest)")
    ap.add_argument("--solve", choices=sorted(SOLVES), default="default",
                    help="the IK's weights: the default, or 'capture' (the capture's trunk, shoulder and hip "
                    "points tracked as they are: nearer the capture on short-trunked subjects, a little slower)")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    args = ap.parse_args(argv)
    setup_logging(args.verbose)
    try:
        user_map = maps.load_maps(args.map) if args.map else None
    except MapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.fps <= 0:
        print("error: --fps must be > 0", file=sys.stderr)
        return 2
    cfg = RetargetConfig.for_solve(args.solve, train_fps=args.fps, iterations=args.iterations,
                                   body_scale=args.body_scale)
    args.segments = args.segments or str(stage_dir("segments"))
    args.clips = args.clips or str(Path(args.segments) / "clips")
    args.out = args.out or str(stage_dir("motions"))
    result = run(args.clips, args.segments, args.out, user_map, cfg, sheets=not args.no_sheet, prefer=args.prefer,
                 whole=args.whole, export_bvh=args.export_bvh, jobs=args.jobs)
    if result["report"]:
        print(format_report(result["report"]))
    for path in result["libraries"]:
        print(f"wrote {path}")
    if result["no_strokes"]:
        print(f"{len(result['no_strokes'])} clip(s) with no stroke, not retargeted: {', '.join(result['no_strokes'])}")
    for line in result["errors"]:
        print(f"refused: {line}", file=sys.stderr)
    if result["inputs"] == 0:
        print(f"error: no mocap_clip artifacts in {args.clips}", file=sys.stderr)
        return EXIT_USAGE
    return exit_code(result["inputs"], len(result["errors"]), len(result["report"]) + len(result["no_strokes"]))
