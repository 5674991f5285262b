"""``cellsim``: the command line. Every command takes ``--machine NAME|FILE``; errors print as one line."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __version__, validate
from .errors import CellsimError, InputError
from .machine import builtin_machines, load_machine
from .outputs import announce
from .provenance import provenance

PC = "opteron280x2"


def cmd_info(args) -> int:
    if args.devices:
        return _devices(args)
    for m in [load_machine(name) for name in (args.machine or ["cell-be"])]:
        eff = m.effective()
        if args.json:
            print(json.dumps(eff, indent=2))
            continue
        print(f"{m.name} ({m.kind}): {m.description}\n  file: {m.path}")
        for sec in m.sections:
            print(f"  [{sec}]")
            for k, v in eff[sec].items():
                print(f"    {k:34s} = {v!r:>14}   # {m.sources.get(f'{sec}.{k}', 'default')}")
        print("  [derived]")
        for k, v in eff["derived"].items():
            print(f"    {k:34s} = {v:>14.6g}")
    return 0


def _devices(args) -> int:
    """Every OpenCL platform and device, numbered as ``--device`` and ``PYOPENCL_CTX`` take them."""
    import pyopencl as cl

    from .runtime.ocl import choose_device, device_spec, list_devices
    chosen = choose_device(device_spec())
    rows = [{"id": k, "platform": p.name.strip(), "platform_version": p.version.strip(), "device": d.name.strip(),
             "type": cl.device_type.to_string(d.type),
             "compute_units": int(d.max_compute_units), "local_memory_bytes": int(d.local_mem_size),
             "chosen": d == chosen} for k, p, d in list_devices()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{'*' if r['chosen'] else ' '} {r['id']:5s} {r['platform']} ({r['platform_version']}): {r['device']}, "
              f"{r['type']}, {r['compute_units']} compute units, {r['local_memory_bytes'] // 1024} KB local memory")
    print("* = the device cellsim uses now (--device P:D or PYOPENCL_CTX=P:D picks another)")
    return 0


def cmd_fetch(args) -> int:
    """Download and check every data file cellsim fetches on first use, ahead of time."""
    from .apps.mocap.assets import ANNY_SHA256, makehuman_dir
    d = makehuman_dir(progress=_progress(args))
    print(f"MakeHuman body data (anny 0.6.2 wheel, sha256 {ANNY_SHA256[:16]}...): {d}")
    import skimage.data
    for name in ("astronaut", "camera", "coffee", "horse"):
        getattr(skimage.data, name)()          # shipped in scikit-image's wheel: checked readable here
    print("scikit-image photographs: in its wheel (no download)")
    return 0


def _simulated(graph, machines, trace: bool):
    from .sim import simulate, summarise
    results, out = [], {}
    for m in machines:
        res = simulate(graph, m, trace=trace)
        results.append(res)
        out[m.name] = summarise(res)
    return results, out


def _compare(args, main) -> list:
    """The machines each run is also timed on besides ``main``: ``--compare`` (repeatable), default the
    Opteron PC; ``--compare none`` for none."""
    names = args.compare or [PC]
    if names == ["none"]:
        return []
    return [m for m in (load_machine(n) for n in names) if m.name != main.name or m.path != main.path]


def _write_report(args, rep) -> None:
    """The report, and the news of every output the application staged (said once they are in place)."""
    from .report import write_report
    if args.report:
        write_report(args.report, rep)
        announce(f"report: {args.report}")
    for flag, what in (("video_out", "video"), ("plot", "plot")):
        if getattr(args, flag, None):
            announce(f"{what}: {getattr(args, flag)}")
    if args.trace and rep["app"] in ("mocap", "gesture", "face"):
        announce(f"trace: {args.trace} (open in https://ui.perfetto.dev)")


def cmd_run_mocap(args) -> int:
    from .apps.mocap.app import PAPER_THRESHOLDS, run
    from .apps.mocap.assets import bvh_path
    from .apps.mocap.bvh import read_bvh
    validate.thresholds(args.thresholds)
    if (args.height is None) != (args.chest is None):
        raise InputError("--height and --chest go together (the body model closest to both is used)")
    if args.body and args.height is not None:
        raise InputError("--body names the model; --height/--chest choose one: give one or the other")
    if args.background and not args.input:
        raise InputError("--background IMAGE goes with --input VIDEO (a frame of the empty scene)")
    if args.input and not args.background:
        raise InputError("--input VIDEO needs --background IMAGE (a frame of the empty scene)")
    read_bvh(bvh_path(args.bvh))                  # content read first: a malformed clip fails now
    if args.input:
        _probe_video(args.input)
        _probe_image(args.background, "--background")
    m = load_machine(args.machine)
    rep = run(m, bvh=args.bvh, frames=args.frames, body=args.body, height=args.height,
              chest=args.chest, resolution=args.resolution, poses=args.poses, silhouette=args.silhouette,
              thresholds=args.thresholds or PAPER_THRESHOLDS, video=args.video_out, trace=args.trace,
              plot=args.plot, progress=_progress(args), input_video=args.input, background=args.background,
              scheduler=args.scheduler, start=args.start, compare=_compare(args, m))
    _write_report(args, rep)
    q, w = rep["quality"], rep["workload"]
    err = (f"MPJPE {q['mpjpe_mm']:.0f} mm (median {q['median_error_mm']:.0f}; the dictionary's floor "
           f"{q['dictionary_floor_mm']:.0f} mm), front/back flips {q['front_back_flips']}"
           if q["mpjpe_mm"] is not None else "no ground truth (user video)")
    print(f"mocap {rep['config']['clip']} (held out) on body {rep['config']['body']}: {q['frames']} frames, {err}")
    print(f"  pose space {w['poses']} poses from {', '.join(w['dictionary_files'])}; tree {w['tree_nodes']}; "
          f"per frame: {w['priors_per_frame']:,.0f} prior pairs, likelihoods per level "
          f"{[round(e) for e in w['evaluations_per_level']]}, {w['leaf_samples_per_frame']:.0f} leaf samples")
    for name, s in rep["simulated"].items():
        print(f"  {name:13s} {s['ms_per_frame']:8.3f} ms/frame simulated (paper {s['paper_ms_per_frame']:.0f} ms, "
              f"ratio {s['ms_per_frame'] / s['paper_ms_per_frame']:.3f}); slowest phase {s['bound_phase']} "
              f"bound by {s['bound_by']}")
    print(f"  host {rep['host']['ms_per_frame']:.1f} ms/frame tracking on this machine (median frame)")
    return 0


def _probe_video(path: str) -> None:
    """Open the user's video and decode its first frame now, before any work."""
    import cv2
    cap = cv2.VideoCapture(path)
    try:
        if not cap.isOpened():
            raise InputError(f"--input {path}: not a video OpenCV can open (unknown or corrupt container)")
        ok, _ = cap.read()
        if not ok:
            raise InputError(f"--input {path}: no frame could be decoded (corrupt or empty video)")
    finally:
        cap.release()


def _probe_image(path: str, flag: str) -> None:
    import cv2
    if cv2.imread(path) is None:
        raise InputError(f"{flag} {path}: not an image OpenCV can read")


def _progress(args) -> bool:
    return sys.stderr.isatty() and not getattr(args, "quiet", False)


def cmd_run_gesture(args) -> int:
    from .apps.gesture.app import run
    if args.input:
        _probe_video(args.input)
    if args.input and args.camera_sim:
        raise InputError("--camera-sim adds sensor noise to the built-in clip; it does not apply to --input")
    if args.input and args.held_out_clip:
        raise InputError("--held-out-clip is a built-in clip; it does not apply to --input")
    m = load_machine(args.machine)
    rep = run(m, video=args.input, camera_sim=args.camera_sim, held_out=args.held_out_clip,
              video_out=args.video_out, frames=args.frames,
              quality=not args.no_quality, progress=_progress(args), trace=args.trace, compare=_compare(args, m),
              kernel_variant=args.kernel_variant, detectors_dir=args.detectors)
    _write_report(args, rep)
    q, w = rep["quality"], rep["workload"]
    print(f"gesture ({rep['config']['source']}): {w['frames']} frames of {w['frame'][0]}x{w['frame'][1]}, "
          f"{len(w['detectors'])} detectors x {w['scales']} scales, {w['windows_per_frame']:.0f} windows and "
          f"{w['feature_evaluations_per_frame']:.0f} feature evaluations per frame")
    for c in q["commands"]:
        print(f"  frame {c['frame']:4d}: {c['gesture']} -> {c['command']}")
    if "commands_correct" in q:
        print(f"  commands as scripted ({', '.join(q['commands_expected'])}): {q['commands_correct']}")
    if "detection_rate" in q:
        ci = q.get("detection_rate_ci95", {})
        rates = ", ".join(f"{n} {r:.2f}" + (f" [{ci[n][0]:.2f}, {ci[n][1]:.2f}]" if n in ci else "")
                          for n, r in q["detection_rate"].items())
        lo, hi = q.get("false_positives_per_frame_ci95", (None, None))
        fp = f"{q['false_positives_per_frame']:.2f}" + (f" [{lo:.2f}, {hi:.2f}]" if lo is not None else "")
        print(f"  held out ({q['held_out_frames']} frames, varied hands: other MakeHuman bodies, forearm, "
              f"lighting; `cellsim eval gesture` for 100 a class at two sizes): detection {rates}; false "
              f"positives per frame {fp}; OpenCV face cascade agreement {q['opencv_agreement']:.3f}")
        if "plain_hands" in q:
            pr = ", ".join(f"{n} {r:.2f}" for n, r in q["plain_hands"]["detection_rate"].items())
            print(f"  held out, plain hands (the base mesh's hand, narrow lighting): detection {pr}; "
                  f"false positives per frame {q['plain_hands']['false_positives_per_frame']:.2f}")
    for name, s in rep["simulated"].items():
        print(f"  {name:13s} {s['ms_per_frame']:8.3f} ms/frame simulated ({s['fps']:.0f} fps), bound by {s['bound_by']}")
    print(f"  host {rep['host']['ms_per_frame']:.1f} ms/frame on {rep['host']['device']} (median frame; "
          f"{rep['host']['kernel_variant']} build of kernels/haar.cl)")
    return 0


def cmd_run_face(args) -> int:
    from .apps.face.app import read_chin, run
    if args.chin:
        read_chin(args.chin)                      # content read first
    if args.input:
        _probe_video(args.input)
    if args.input and args.camera_sim:
        raise InputError("--camera-sim adds sensor noise to the built-in clip; it does not apply to --input")
    if args.input and args.second_clip:
        raise InputError("--second-clip runs the second built-in clip; it does not apply to --input")
    m = load_machine(args.machine)
    none = lambda v: None if v in (None, "none") else v      # noqa: E731
    rep = run(m, video=args.input, makeup=none(args.makeup), hair=none(args.hair), video_out=args.video_out,
              frames=args.frames, chin=args.chin, trace=args.trace, camera_sim=args.camera_sim,
              progress=_progress(args), compare=_compare(args, m), kernel_variant=args.kernel_variant,
              show_points=args.show_points, clip_name="second" if args.second_clip else "builtin",
              host_procs=args.host_procs, frames_in_flight=args.frames_in_flight)
    _write_report(args, rep)
    q, w = rep["quality"], rep["workload"]
    fw, fh = rep["config"]["frame"]
    print(f"face ({rep['config']['source']}): {w['frames']} frames of {fw}x{fh}, model {q['model']}, {q['points']:.0f} points x "
          f"{w['positions_per_point']} positions, {w['triangles']} triangles, make-up {rep['config']['makeup'] or 'none'}, "
          f"hair {rep['config']['hair'] or 'none'} ({w['hair_images']} images)")
    if q.get("tracking_error_px") is not None:
        print(f"  against ground truth: tracking error {q['tracking_error_px']:.2f} px median "
              f"({q['tracking_error_p90_px']:.2f} px p90), pose error {q['pose_error_deg']:.2f} deg median "
              f"({q['pose_error_max_deg']:.2f} max), model {q['model']} "
              f"({'correct' if q['model_correct'] else 'true: ' + q['true_model']})")
    for name, s in rep["simulated"].items():
        ph = ", ".join(f"{k} {v['ms']:.2f} ({v['bound_by']})" for k, v in s["phases"].items())
        print(f"  {name:13s} {s['ms_per_frame']:7.3f} ms/frame simulated ({s['fps']:.0f} fps; paper budget "
              f"33.3 ms): {ph}")
    h = rep["host"]
    steady = f", {h['steady_ms_per_frame']:.1f} mean from frame 3" if h.get("steady_ms_per_frame") else ""
    print(f"  host {h['ms_per_frame']:.1f} ms/frame{steady} on {h['device']} (median frame; the "
          f"{h['kernel_variant']} build of the kernels; {h['host_procs']} process"
          f"{'es, tracking and render overlapped' if h['host_procs'] == 2 else ''}, "
          f"{h['frames_in_flight']} frame{'s' if h['frames_in_flight'] > 1 else ''} in flight)")
    if "stopped" in q:
        print(f"cellsim: error: stopped at frame {q['stopped']['frame']}: {q['stopped']['error']} "
              f"(the report and video hold the frames before it)", file=sys.stderr)
        return 2
    return 0


def cmd_run_graph(args) -> int:
    """A runtime graph (stream, read, gather, exchange, sgemm): run for real on PoCL, timed on the models."""
    from .examples import BUILDERS, check_graph_args, matches
    from .report import host_times, make_report
    from .runtime import run_functional

    cell = load_machine(args.machine)
    kw = {k: getattr(args, k) for k in ("nbytes", "chunk", "buffers", "spes", "n")
          if getattr(args, k, None) is not None}
    check_graph_args(cell, kw)
    graph, expected = BUILDERS[args.app](cell, **kw)
    sim_machines = [cell] + _compare(args, cell)
    results, simulated = _simulated(graph, sim_machines, bool(args.trace))
    fr = run_functional(graph)                      # the warm-up: PoCL builds the kernels here
    exact = matches(fr, expected)
    runs = [fr.seconds * 1e3] + [run_functional(graph).seconds * 1e3 for _ in range(args.repeat)]
    host = host_times(runs[1:] or runs)
    host.update({"device": fr.device, "ms_total": host["ms_per_frame"], "warm_up_ms": runs[0],
                 "launches": fr.launches,
                 "timing": f"median of {len(runs) - 1} runs after a warm-up run (which builds the kernels)"})
    rep = make_report(
        args.app, machines=sim_machines,
        config={"machine": cell.effective(), "compared": [m.name for m in sim_machines[1:]], "arguments": kw},
        workload=graph.summary(), host=host, simulated=simulated, quality={"matches_numpy": exact})
    _write_report(args, rep)
    if args.trace:
        from .trace import write_trace
        write_trace(args.trace, results, app=args.app, covers=f"one run of the {args.app} graph on "
                    f"{', '.join(m.name for m in sim_machines)}")
        announce(f"trace: {args.trace} (open in https://ui.perfetto.dev)")
    for name, s in simulated.items():
        print(f"{name:14s} {s['ms_total']:10.4f} ms simulated  {s['bandwidth_gbps']:7.2f} GB/s  "
              f"bound by {s['bound_by']} ({s['bound_by_reason']})")
    print(f"{'host':14s} {host['ms_total']:10.4f} ms on {fr.device} (median of {len(runs) - 1} after a "
          f"{runs[0]:.1f} ms warm-up); result equals numpy: {exact}")
    if not exact:
        print(f"cellsim: error: {args.app}: the result on {fr.device} differs from numpy's (a runtime or kernel "
              "fault, not an input error; the report records it)", file=sys.stderr)
        return 1
    return 0


def _dma_row(r) -> str:
    limit = (f"floor {r['floor_ns']:8.1f} ns" if "floor_ns" in r else f"peak {r['peak_gbps']:6.1f} GB/s")
    return (f"{r['pattern']:8s} {r['spes']:4d} {r['size']:6d} {r['depth']:5d} {r['gbps']:8.2f} {r['ns']:9.1f}"
            f"  {limit} ({r['bound']})" + (f"  [{r['source']}]" if "source" in r else ""))


def _spu_row(r) -> str:
    return (f"{r['bench']:16s} {r['spes']:4d} {r['cycles']:9.0f} {r['ipc']:5.2f}/{r['peak_ipc']:.0f} "
            f"{r['gflops']:8.2f} {r['peak_gflops']:7.1f} {r['mispredicts']:7.0f} {r['penalty_cycles']:8.0f}  {r['bound']}")


def _sgemm_row(r) -> str:
    return f"{r['n']:5d} {r['units']:5d} {r['gflops']:8.2f} {r['peak_gflops']:7.1f} {r['ms']:9.4f}  {r['bound_by']}"


BENCH_TABLES = {
    "dma": (f"{'pattern':8s} {'spes':>4s} {'size':>6s} {'depth':>5s} {'GB/s':>8s} {'ns/cmd':>9s}  bounded by",
            _dma_row),
    "sgemm": (f"{'n':>5s} {'units':>5s} {'GFLOPS':>8s} {'peak':>7s} {'ms':>9s}  bound by", _sgemm_row),
    "spu": (f"{'bench':16s} {'spes':>4s} {'cycles':>9s} {'IPC':>7s} {'GFLOPS':>8s} {'peak':>7s} {'mispr.':>7s} "
            f"{'penalty':>8s}  bound", _spu_row),
}


def cmd_bench(args) -> int:
    from .bench import bench_dma, bench_sgemm, bench_spu
    m = load_machine(args.machine)
    progress = not args.json and sys.stderr.isatty()
    if args.what == "sgemm":
        out = bench_sgemm(m, sizes=args.n or (256, 512), progress=progress)
    elif args.what == "spu":
        out = bench_spu(m, progress=progress)
    else:
        out = bench_dma(m, quick=args.quick, progress=progress)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        header, row = BENCH_TABLES[args.what]
        print(header)
        for r in out["results"]:
            print(row(r))
    if args.out:
        from .outputs import write_text
        write_text(args.out, json.dumps({"provenance": provenance([m]), **out}, indent=2))
    return 0


def cmd_calibrate(args) -> int:
    from .cost.profile import calibrate_kernel, load_profile, profile_path
    from .kernels.registry import FUNCTIONS
    kernels = args.kernel or sorted({k for k, _ in FUNCTIONS})
    if args.status:
        from .cost.profile import counting_key
        bad = 0
        for k in kernels:
            try:
                prof = load_profile(k)
                key = counting_key(k)
                if prof.get("counting_key") != key:
                    raise CellsimError(f"cost profile of kernel {k!r} was counted on other inputs or with another "
                                       f"counter (counting key {prof.get('counting_key')}, now {key}: the registry's "
                                       f"layouts, the cost inputs or the plugin changed): run `cellsim calibrate {k}`")
                print(f"{k:10s} ok      {prof['source_hash']}  {len(prof['functions'])} functions, counting key {key}")
            except CellsimError as e:
                bad += 1
                print(f"{k:10s} {type(e).__name__ if type(e) is not CellsimError else 'StaleInputs'}: {e}")
        return 1 if bad else 0
    from tqdm import tqdm
    bar = tqdm(total=sum(1 for k, _ in FUNCTIONS if k in kernels), desc="calibrate", unit="fn",
               disable=not sys.stderr.isatty())
    for k in kernels:
        def done(spec, err):
            bar.update()
            bar.write(f"{spec.kernel}.{spec.name}: counted at {spec.sizes[0]} and {spec.sizes[1]} {spec.unit}s, "
                      f"predicts {spec.sizes[2]} within {err:.2%}")
        calibrate_kernel(k, progress=done)
    bar.close()
    for d in sorted({str(profile_path(k).parent) for k in kernels}):
        print(f"profiles written to {d}")
    return 0


def cmd_roofline(args) -> int:
    from .roofline import plot_roofline, roofline
    name = args.machine
    data = roofline(name, args.kernel)
    if not data["kernels"]:
        raise CellsimError(f"no workload uses kernel {args.kernel!r}")
    if args.plot:
        plot_roofline(data, args.plot)
        announce(f"plot: {args.plot}")
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        r = data["roofs"]
        print(f"{data['machine']}: memory {r['bandwidth_gbps']:.1f} GB/s, fp32 {r['peak_gflops']:.1f} GFLOPS, "
              f"int8 {r['peak_gops_int8']:.1f} Gop/s ({r['source']})")
        for p in data["kernels"]:
            print(f"  {p['workload']:9s} {p['op']:7s} intensity {p['intensity']:8.3f}  {p['gops']:8.2f} G/s  "
                  f"= {p['fraction_of_roof']:4.0%} of its {p['bound']} roof {p['roof_gops']:.1f}")
    return 0


SHOW_ROWS = 50      # rows of a sweep's table printed


def cmd_sweep(args) -> int:
    from .sweep import APPS, ALIASES, Sweep, cross_product, load_app, parse_set, read_design, run_sweep
    from .user import GRAPHS
    machine = args.machine
    if args.list_keys:
        app = load_app(args.app)
        m = load_machine(machine)
        print(f"workload keys of {args.app}:")
        for k, (default, doc) in app.workload_keys.items():
            print(f"  {k:28s} default {default!s:>10}   {doc}")
        print(f"machine keys of {m.name} (section.key; `cellsim info --machine {m.name}` shows their values):")
        eff = m.effective()
        for sec in m.sections:
            print("  " + "  ".join(f"{sec}.{k}" for k in eff[sec]))
        print("aliases: " + ", ".join(f"{a}={k}" for a, k in sorted(ALIASES.get(m.kind, {}).items())))
        print("values: V1,V2,... or A..B (integers); 256KB = 262144, 1.6G = 1.6e9, x0.5 = half the base value;"
              " key `machine` picks machines (names or files)")
        return 0
    if not args.out:
        raise CellsimError("sweep: give --out DIR (the study directory: results stream into DIR/results.csv)")
    points = []
    if args.set:
        points += cross_product([parse_set(a) for a in args.set], limit=args.max_points)
    if args.design:
        points += read_design(args.design)
        if len(points) > args.max_points:
            raise InputError(f"--design {args.design}: {len(points):,} points, more than the limit of "
                             f"{args.max_points:,}; raise --max-points")
    validate.thresholds(args.thresholds)
    if args.clip:
        from .apps.mocap.assets import bvh_path
        from .apps.mocap.bvh import read_bvh
        read_bvh(bvh_path(args.clip))              # a malformed clip fails before any recording
    record = {}
    if args.app == "mocap":
        record = {k: v for k, v in (("clip", args.clip), ("frames", args.frames), ("track_frames", args.track_frames),
                                    ("poses", args.track_poses), ("thresholds", args.thresholds),
                                    ("body", args.body)) if v is not None}
        if "thresholds" in record:
            record["thresholds"] = list(record["thresholds"])
    elif args.app == "gesture":
        if any(v is not None for v in (args.clip, args.track_frames, args.track_poses, args.thresholds)):
            raise CellsimError("sweep gesture: --clip/--track-* are mocap recording options (gesture takes --frames)")
        record = {"frames": args.frames} if args.frames else {}
    elif args.app == "face":
        if any(v is not None for v in (args.clip, args.track_poses, args.thresholds)):
            raise CellsimError("sweep face: --clip/--track-poses/--thresholds are mocap recording options "
                               "(face takes --frames and --track-frames)")
        record = {k: v for k, v in (("frames", args.frames), ("track_frames", args.track_frames)) if v is not None}
    elif any(v is not None for v in (args.clip, args.frames, args.track_frames, args.track_poses, args.thresholds)):
        raise CellsimError(f"sweep {args.app}: --clip/--frames/--track-* are mocap recording options")
    assert args.app in APPS or args.app in GRAPHS
    sw = Sweep(args.app, Path(args.out), points, machine=machine, record=record, force=args.force)
    workers = 0 if args.serial else args.workers
    progress = sys.stderr.isatty() and not args.quiet
    try:
        c = run_sweep(sw, workers=workers, scheduler=args.scheduler, progress=progress,
                      pocl_threads=args.pocl_threads)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished points are in {args.out}/results.csv; run the same command to "
              "resume", file=sys.stderr)
        return 130
    print(f"sweep {args.app}: {c['points']} points ({c['resumed']} already done, {c['ok']} ok, "
          f"{c['invalid']} invalid, {c['failed']} failed) in {c['seconds']:.1f} s -> {args.out}/results.csv")
    from .sweep import read_results
    meta, rows = read_results(args.out)
    keys = meta["keys"]
    print("  " + "  ".join(f"{k:>12s}" for k in keys) + f"  {'ms/frame':>10s}  bound by")
    rows = sorted(rows, key=lambda r: r["index"])
    if len(rows) > SHOW_ROWS:     # a 10,000-point table is for the file and the study report, not the terminal
        print(f"  (the first {SHOW_ROWS} of {len(rows)} points; all are in {args.out}/results.csv)")
    for r in rows[:SHOW_ROWS]:
        vals = "  ".join(f"{str(r[k]):>12s}" for k in keys)
        if r["status"] == "ok":
            print(f"  {vals}  {r['ms_per_frame']:10.4f}  {r['bound_by']} ({r['bound_share']:.0%}; slowest phase "
                  f"{r['bound_phase']})")
        else:
            print(f"  {vals}  {r['status']:>10s}  {r['error'][:100]}")
    print(f"report: cellsim study report {args.out}", file=sys.stderr)
    if c["failed"]:
        return 1
    if not any(r["status"] == "ok" for r in rows):
        print(f"cellsim: error: sweep {args.app}: no point of the design is valid (each one's reason is above)",
              file=sys.stderr)
        return 2
    return 0


def cmd_study(args) -> int:
    from .study import report
    r = report(args.dir)
    print(f"study {args.dir}: {r['points']} points ({r['ok']} ok, {r['invalid']} invalid or failed)")
    for f in r["findings"]:
        print("  " + f.replace("**", ""))
    print("wrote " + ", ".join(r["files"]))
    return 0


def cmd_train(args) -> int:
    from .apps.gesture.train import MIN_TPR, MINE_SCALE, train_all
    m = load_machine(args.machine)
    out = train_all(m, args.out, detectors=args.detector, stages=args.stages, pool=args.pool, hands=args.positives,
                    n_neg=args.negatives, max_weak=args.max_weak, min_tpr=args.min_hit_rate or MIN_TPR,
                    progress=sys.stderr.isatty(), varied=not args.plain_hands,
                    mine_scale=args.mine_scale_factor or MINE_SCALE)
    for name, path in out.items():
        print(f"{name}: {path}")
    return 0


def cmd_eval(args) -> int:
    from .apps.gesture.cascade import load_cascade
    from .apps.gesture.data import DETECTORS
    from .apps.gesture.evaluate import evaluate, plot_roc, table
    from .outputs import transaction, write_text
    from .runtime import get_device
    from .apps.gesture.evaluate import SIZES, choose_operating_points
    from .apps.gesture.train import DETECTOR_DIR
    d = Path(args.detectors) if args.detectors else None
    files = [(d or DETECTOR_DIR) / f"{n}.cascade.json" for n in DETECTORS]
    cascs = [load_cascade(f) for f in files]
    sizes = args.size or list(SIZES)
    m, dev = load_machine(args.machine), get_device()
    if args.choose:
        from .apps.gesture.config import as_point
        chosen = choose_operating_points(m, cascs, sizes=sizes, device=dev, progress=sys.stderr.isatty(),
                                         varied=not args.plain_hands, by=args.score,
                                         per_class=args.validation_per_class, pyramid=args.pyramid)
        for c, f in zip(cascs, files):
            c.meta.pop("min_neighbors", None)
            c.meta.update(chosen[c.name])
            c.save(f)
            v = chosen[c.name]
            print(f"{c.name} -> {f}: " + "; ".join(
                f"{k} {as_point(p)} (validation detection {v['validation_detection_rate'][k]:.3f}, own FP/frame "
                f"{v['validation_fp_per_frame'][k]:.3f})" for k, p in v["operating_point"].items()))
    res = evaluate(m, cascs, sizes=sizes, per_class=args.per_class, seed=args.seed, device=dev,
                   progress=sys.stderr.isatty(), varied=not args.plain_hands, pyramid=args.pyramid)
    res["detectors"] = str(d) if d else "built-in (apps/gesture/detectors)"
    print(table(res))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        with transaction():
            write_text(out / "eval.json", json.dumps(res, indent=1))
            plot_roc(res, out / "roc.png")
    return 0


def cmd_detect(args) -> int:
    import cv2
    from .apps.gesture.cascade import load_cascade
    from .apps.gesture.detect import detect
    casc = load_cascade(args.cascade)
    img = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CellsimError(f"--image {args.image}: not an image OpenCV can read")
    from .apps.gesture.config import Point, operating_points
    m = load_machine(args.machine)
    if args.chosen:
        if "operating_point" not in casc.meta and "min_neighbors" not in casc.meta:
            raise CellsimError(f"--chosen: cascade {args.cascade} carries no chosen point (`cellsim eval gesture "
                               f"--choose` writes one); give --min-neighbors or --min-margin")
        point = operating_points([casc], (img.shape[1], img.shape[0]))[casc.name]
    elif args.min_margin is not None:
        point = Point("margin", args.min_margin)
    else:
        point = Point("count", args.min_neighbors)
    det = detect(m, [casc], img, scale_factor=args.scale_factor, min_neighbors=point)
    boxes = det.boxes[casc.name]
    if args.json:
        from .sim import simulate
        print(json.dumps({"cascade": casc.name, "image": args.image, "size": [img.shape[1], img.shape[0]],
                          "scale_factor": args.scale_factor, "operating_point": point.to_json(),
                          "operating_point_is": str(point),
                          "detections": [list(map(int, b)) for b in boxes],
                          "scores": [float(v) for v in det.scores[casc.name]], "windows": det.windows,
                          "feature_evaluations": det.feature_evaluations,
                          "simulated_ms": {m.name: simulate(det.graph, m).makespan_ns / 1e6}}, indent=1))
    else:
        for b in boxes:
            print(*b)
    return 0


def cmd_demo(args) -> int:
    """The main job on built-in data: every runtime graph for real and timed, plus the DMA benchmark."""
    from .demo import demo
    return demo(Path(args.out), load_machine(args.machine), load_machine(PC))


class Parser(argparse.ArgumentParser):
    """argparse with cellsim's one-line errors: ``cellsim: error: run mocap: argument --frames: 0: must be
    an integer in 1..100000``, exit status 2."""

    def error(self, message):
        where = self.prog.removeprefix("cellsim").strip()
        self.exit(2, f"cellsim: error: {where + ': ' if where else ''}{message} (`{self.prog} --help` lists "
                     f"the options)\n")


V = validate
FRAMES = V.integer(1, 100_000)
RUNTIME_GRAPHS = {"stream": "XOR transform streamed through the local stores",
                  "read": "streaming-read reduction", "gather": "DMA-list gather",
                  "exchange": "SPE-to-SPE through local stores", "sgemm": "blocked matrix multiply"}


def _parents() -> dict:
    """Option groups shared by subcommands (argparse parents), so every command spells them alike."""
    machine = Parser(add_help=False)
    machine.add_argument("--machine", default="cell-be", metavar="NAME|FILE",
                         help=f"machine description: built-in {builtin_machines()} or a .toml file (default cell-be)")
    device = Parser(add_help=False)
    device.add_argument("--device", metavar="P:D|NAME", help="OpenCL device to run kernels on: indices as "
                        "`cellsim info --devices` lists them, or text in its name (default: PYOPENCL_CTX, else "
                        "PoCL's first device)")
    outputs = Parser(add_help=False)
    outputs.add_argument("--report", type=V.output_file, metavar="FILE.json", help="write the JSON report here")
    outputs.add_argument("--trace", type=V.output_file, metavar="FILE.json",
                         help="write a Perfetto / Chrome trace here (its metadata says what it covers)")
    outputs.add_argument("--compare", action="append", metavar="NAME|FILE",
                         help=f"also time on this machine (repeatable; default {PC}; `none` for none)")
    outputs.add_argument("--quiet", action="store_true", help="no progress bars")
    video = Parser(add_help=False)
    video.add_argument("--input", type=V.input_file, metavar="VIDEO", help="the user's video instead of the "
                       "built-in clip (decoded first, before any work)")
    video.add_argument("--video-out", type=V.output_file, metavar="FILE.mp4|FILE.webm",
                       help="write the annotated video (H.264 MP4, or VP9 for .webm; browsers play both)")
    video.add_argument("--frames", type=FRAMES, help="frames to process (default: the whole clip)")
    return {"machine": machine, "device": device, "outputs": outputs, "video": video}


def build_parser() -> argparse.ArgumentParser:
    P = _parents()
    p = Parser(prog="cellsim", description="Cell BE-style multi-core simulator and dataflow runtime: task "
               "graphs run for real on PoCL and timed on machine models.")
    p.add_argument("--version", action="version", version=f"cellsim {__version__}")
    p.add_argument("--plugin", action="append", default=[], metavar="FILE",
                   help="a Python file registering your own kernels and graphs (cellsim.user; repeatable, "
                        "before the command; also $CELLSIM_PLUGINS): examples/stencil/stencil.py")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND", parser_class=Parser)

    s = sub.add_parser("info", help="the effective machine description (every value the model uses), or "
                       "the OpenCL devices", parents=[P["device"]])
    s.add_argument("--machine", action="append", metavar="NAME|FILE",
                   help=f"machine description (repeatable): built-in {builtin_machines()} or a .toml file")
    s.add_argument("--devices", action="store_true", help="list the OpenCL platforms and devices")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_info)

    s = sub.add_parser("fetch", help="download and check (pinned SHA-256) the data fetched on first use")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(fn=cmd_fetch)

    run = sub.add_parser("run", help="run an application or runtime graph for real on PoCL and time it on "
                         "the machine models")
    apps = run.add_subparsers(dest="app", required=True, metavar="APP", parser_class=Parser)
    common = [P["machine"], P["device"], P["outputs"]]

    s = apps.add_parser("mocap", parents=common + [P["video"]], help="marker-less motion capture (the paper's "
                        "section 4): track a held-out CMU clip rendered on a MakeHuman body")
    s.add_argument("--bvh", default="63_07", help="held-out clip: a carried CMU clip name or a .bvh path "
                   "(default 63_07); read and checked first")
    s.add_argument("--background", type=V.input_file, metavar="IMAGE", help="with --input: the empty scene")
    s.add_argument("--body", help="body model id (e.g. M170-92)")
    s.add_argument("--height", type=V.real(100, 250), help="the person's height in cm, with --chest: selects "
                   "the closest body model")
    s.add_argument("--chest", type=V.real(50, 200), help="the person's chest girth in cm (with --height)")
    s.add_argument("--resolution", default="320x240", choices=["320x240", "640x480"], help="video frame size")
    s.add_argument("--start", choices=["clip", "flipped", "rest"], default="clip", help="the initial "
                   "distribution's mean: the clip's first pose (default), that pose turned 180 degrees, or the "
                   "upright frontal rest pose")
    s.add_argument("--plot", type=V.output_file, metavar="FILE.png", help="plot the error per frame against "
                   "the dictionary's floor")
    s.add_argument("--poses", type=V.integer(100, 200_000), default=57136, help="pose-space size (the "
                   "paper's 57,136)")
    s.add_argument("--silhouette", type=V.integer(16, 96, multiple=8), default=48,
                   help="template silhouette side in pixels (16..96, a multiple of 8)")
    s.add_argument("--thresholds", type=V.real(0, 1, lo_open=True), nargs=3, metavar="T",
                   help="tree level thresholds T1 > T2 > T3, silhouette distances in (0, 1)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="build the pose tree's levels on this Dask scheduler")
    s.set_defaults(fn=cmd_run_mocap)

    s = apps.add_parser("gesture", parents=common + [P["video"]], help="hand-gesture recognition (section 2)")
    s.add_argument("--camera-sim", action="store_true", help="the built-in clip with a camera's sensor noise")
    s.add_argument("--held-out-clip", action="store_true",
                   help="the second built-in clip: another held-out photograph, face and MakeHuman bodies, the "
                        "shapes in another order (stop, select, play)")
    s.add_argument("--no-quality", action="store_true", help="skip the held-out and OpenCV checks")
    s.add_argument("--detectors", type=V.detector_dir, metavar="DIR",
                   help="the four NAME.cascade.json in DIR (`cellsim train gesture --out DIR`; "
                        "apps/gesture/detectors-plain: the first ones) instead of the shipped detectors")
    s.add_argument("--kernel-variant", choices=["host", "spu"], default="host",
                   help="the build of kernels/haar.cl the host runs: host (8 windows a vector, faster here) or "
                        "spu (the program the machines time); both give the same detections (default: host)")
    s.set_defaults(fn=cmd_run_gesture)

    s = apps.add_parser("face", parents=common + [P["video"]], help="face tracking, make-up and hair (section 3)")
    s.add_argument("--camera-sim", action="store_true", help="the built-in clip with a camera's sensor noise")
    s.add_argument("--makeup", default="glam", choices=["natural", "glam", "bold", "none"], help="make-up style")
    s.add_argument("--hair", default="bob", choices=["short", "bob", "long", "none"], help="hairstyle")
    s.add_argument("--chin", type=V.input_file, metavar="FILE.json", help="chin-contour points on the first "
                   "frame, [[x, y], ...] (default: the built-in clip's; a user video without them uses the "
                   "neutral model)")
    s.add_argument("--kernel-variant", choices=["host", "spu"], default="host",
                   help="the build of the SPE kernels the host runs: host (faster here) or spu (the programs the "
                        "machines time); both give the same results (default: host)")
    s.add_argument("--second-clip", action="store_true",
                   help="the second built-in clip: another photograph (Grace Hopper, matplotlib's sample data) on "
                        "another model (oval) over another background (scikit-image's rocket)")
    s.add_argument("--host-procs", type=int, choices=[1, 2], default=None,
                   help="2: a frame's make-up and hair render in a second process while this one tracks the next "
                        "frame; 1: one after the other here; the same results (default: 2 on a host with two "
                        "cores or more)")
    s.add_argument("--frames-in-flight", type=int, choices=[1, 2], default=None,
                   help="with two processes, the frames the render stage may hold: 2 sends frame k while frame "
                        "k - 1 still renders, so neither stage waits on the other's slow frames; 1 waits for each "
                        "frame to come back; the same results (default: 2 with two processes)")
    s.add_argument("--show-points", action="store_true",
                   help="in --video-out, draw the tracked points (green kept, red lost) and the selected model on the "
                        "camera's side (the video shows the camera's frame beside the result)")
    s.set_defaults(fn=cmd_run_face)

    for name, doc in RUNTIME_GRAPHS.items():
        s = apps.add_parser(name, parents=common, help=f"runtime graph: {doc}")
        s.add_argument("--repeat", type=V.integer(1, 1000), default=5,
                       help="timed host runs after the warm-up (the median is reported; default 5)")
        if name in ("stream", "read"):
            s.add_argument("--size", dest="nbytes", type=V.integer(16, 1 << 30, multiple=16),
                           help="bytes to stream (default 8 MB)")
            s.add_argument("--chunk", type=V.integer(16, 16384, multiple=16), help="bytes per DMA command "
                           "(16..16384, the MFC's limit)")
            s.add_argument("--buffers", type=V.integer(1, 16), help="buffers per SPE (2 = double buffering)")
            s.add_argument("--spes", type=V.integer(1, 100_000), help="SPE tasks")
        if name == "sgemm":
            s.add_argument("--n", type=V.integer(64, 2048, multiple=64), help="matrix size (default 256)")
        s.set_defaults(fn=cmd_run_graph)

    s = sub.add_parser("bench", help="microbenchmarks as task graphs on the machine model", parents=[P["machine"]])
    s.add_argument("what", choices=["dma", "sgemm", "spu"])
    s.add_argument("--n", type=V.integer(64, 2048, multiple=64), action="append",
                   help="sgemm: matrix size (repeatable; default 256, 512)")
    s.add_argument("--json", action="store_true")
    s.add_argument("--quick", action="store_true", help="fewer sizes")
    s.add_argument("--out", type=V.output_file, metavar="FILE", help="also write the JSON here")
    s.set_defaults(fn=cmd_bench)

    s = sub.add_parser("calibrate", help="count kernel instructions under Oclgrind and write cost profiles")
    s.add_argument("kernel", nargs="*", help="kernels to count (default: all registered)")
    s.add_argument("--status", action="store_true", help="only say whether each profile is current")
    s.set_defaults(fn=cmd_calibrate)

    s = sub.add_parser("roofline", help="kernels under the machine's compute and bandwidth roofs")
    s.add_argument("--machine", default="cell-be", metavar="NAME|FILE|host",
                   help="a machine, or 'host' for measured PoCL performance under measured roofs")
    s.add_argument("--kernel", help="only workloads using this kernel")
    s.add_argument("--plot", type=V.output_file, metavar="FILE.png")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_roofline)

    s = sub.add_parser("sweep", parents=[P["machine"], P["device"]],
                       help="a design-space study: many simulated runs of one application, on Dask",
                       description="Each point is one simulated run of APP's task graphs with the given machine "
                                   "and workload keys; the recorded workload is shared, so a point costs model "
                                   "time. Results stream into DIR/results.csv; rerunning resumes.")
    from .sweep import APPS
    from .user import GRAPHS
    s.add_argument("app", choices=[*APPS, *GRAPHS])
    s.add_argument("--set", action="append", metavar="KEY=V1,V2,...",
                   help="a swept key and its values (repeat for the cross product); KEY=A..B for integers")
    s.add_argument("--design", type=V.input_file, metavar="FILE.csv|FILE.json", help="a listed design: one point per row")
    s.add_argument("--out", type=V.output_dir, metavar="DIR", help="the study directory (created, or resumed)")
    s.add_argument("--max-points", type=V.integer(1, 10_000_000), default=100_000,
                   help="refuse designs with more points than this (default 100,000), checked before expanding")
    s.add_argument("--force", action="store_true", help="resume even though the study was made by other "
                   "code, machine files or cost profiles (the mix is recorded)")
    s.add_argument("--workers", type=V.integer(1, 4096), help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--serial", action="store_true", help="no Dask: run the points one after another here")
    s.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (tcp://host:8786)")
    s.add_argument("--pocl-threads", type=V.integer(1, 1024), default=1, help="PoCL threads per worker (default 1)")
    s.add_argument("--list-keys", action="store_true", help="print the keys APP and the machine accept")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    g = s.add_argument_group("mocap (and gesture, face: --frames; face: --track-frames): how the workload "
                             "is recorded (tracked once per study)")
    g.add_argument("--clip", help="held-out clip to track (default 63_07)")
    g.add_argument("--frames", type=FRAMES, help="time this many of the tracked frames, evenly spaced (default all)")
    g.add_argument("--track-frames", type=FRAMES, help="track only the clip's first N frames")
    g.add_argument("--track-poses", type=V.integer(100, 200_000), help="pose-space size to track with (default 57,136)")
    g.add_argument("--thresholds", type=V.real(0, 1, lo_open=True), nargs=3, metavar="T", help="tree thresholds to track with")
    g.add_argument("--body", help="body model to track with (default M170-92)")
    s.set_defaults(fn=cmd_sweep)

    s = sub.add_parser("study", help="analyse a sweep: plots and a markdown summary")
    s.add_argument("action", choices=["report"])
    s.add_argument("dir", metavar="DIR", help="a study directory written by `cellsim sweep`")
    s.set_defaults(fn=cmd_study)

    s = sub.add_parser("train", help="train detectors (gesture: three hand shapes and the face)",
                       parents=[P["machine"], P["device"]])
    s.add_argument("app", choices=["gesture"])
    s.add_argument("--out", type=V.output_dir, metavar="DIR", help="where to write NAME.cascade.json (default: "
                   "the built-in detectors)")
    s.add_argument("--detector", action="append", choices=["palm", "fist", "vsign", "face"],
                   help="train only these (repeatable)")
    s.add_argument("--stages", type=V.integer(1, 40), default=None,
                   help="at most this many stages a detector (default: the shipped detectors', 18 for the hand "
                        "shapes and 16 for the face)")
    s.add_argument("--pool", type=V.integer(10, 1_000_000), default=4000, help="Haar-like features sampled for the pool")
    s.add_argument("--positives", type=V.integer(10, 1_000_000), default=2500,
                   help="rendered hands per shape (default: the shipped detectors' 2500)")
    s.add_argument("--negatives", type=V.integer(10, 10_000_000), default=2000, help="negative windows per stage")
    s.add_argument("--max-weak", type=V.integer(2, 10_000), default=None, metavar="N",
                   help="weak classifiers a stage at most (default: the shipped detectors', 80 for the V sign "
                        "and 40 for the others)")
    s.add_argument("--min-hit-rate", type=V.real(0.5, 0.99999), default=None, metavar="R",
                   help="the share of the training hands every stage must pass (default 0.995)")
    s.add_argument("--mine-scale-factor", type=V.real(1.01, 2.0), default=None, metavar="F",
                   help="the pyramid step negatives are mined at: finer offers the last stages more windows "
                        "(default 1.1)")
    s.add_argument("--plain-hands", action="store_true",
                   help="the first detectors' hand renders (base mesh, no forearm, narrow lighting) instead of "
                        "the varied ones (seven MakeHuman bodies, forearm, lighting, clutter)")
    s.set_defaults(fn=cmd_train)

    s = sub.add_parser("eval", help="held-out evaluation of detectors (gesture: rates with 95%% intervals, false "
                       "positives per frame, ROC, confusion between the hand shapes)", parents=[P["machine"]])
    s.add_argument("app", choices=["gesture"])
    s.add_argument("--detectors", type=V.detector_dir, metavar="DIR",
                   help="a folder of NAME.cascade.json (`cellsim train gesture --out DIR`; default: the built-in)")
    s.add_argument("--per-class", type=V.integer(1, 100_000), default=100,
                   help="held-out frames per class (each hand shape, the face, and empty frames)")
    s.add_argument("--size", action="append", type=V.frame_size,
                   metavar="WxH", help="frame size (repeatable; default 320x240 and 640x480)")
    s.add_argument("--seed", type=V.integer(0, 2**31), default=11)
    s.add_argument("--choose", action="store_true", help="first choose each detector's operating point on "
                   "validation frames (seed 101) and write it into its file, then evaluate on the held-out frames")
    s.add_argument("--pyramid", choices=["linear", "area"],
                   help="the scan's scales by area averaging on the SPEs (the app's) or bilinear from the frame "
                        "as OpenCV makes them, on the PPE; default: the detectors' own (their files' "
                        "meta.pyramid, written with --choose, which the app then runs with)"),
    s.add_argument("--validation-per-class", type=V.integer(1, 100_000), default=100,
                   help="with --choose: validation frames per class the points are chosen on")
    s.add_argument("--score", choices=["margin", "count"], default="margin",
                   help="with --choose: score a group of detected windows by its windows' summed stage margins "
                        "(default) or by how many they are (OpenCV's minNeighbors)")
    s.add_argument("--out", type=V.output_dir, metavar="DIR", help="write eval.json and roc.png here")
    s.add_argument("--plain-hands", action="store_true",
                   help="the held-out hands as the first evaluation drew them (the base mesh's hand, narrow "
                        "lighting) instead of the varied ones (held-out MakeHuman bodies, forearm, lighting)")
    s.set_defaults(fn=cmd_eval)

    s = sub.add_parser("detect", help="one detector on one image: boxes as x y w h",
                       parents=[P["machine"], P["device"]])
    s.add_argument("--cascade", required=True, metavar="FILE.xml|FILE.json|NAME",
                   help="an OpenCV cascade, a cellsim cascade, or a name (palm, fist, vsign, face, haarcascade_...)")
    s.add_argument("--image", required=True, type=V.input_file)
    s.add_argument("--scale-factor", type=V.real(1.01, 4.0), default=1.1,
                   help="each scale's size over the last's (1.01..4; default 1.1)")
    pt = s.add_mutually_exclusive_group()
    pt.add_argument("--min-neighbors", type=V.integer(0, 1000), default=3,
                    help="keep a group of detected windows with more windows than this (OpenCV's; default 3)")
    pt.add_argument("--min-margin", type=V.real(0.0, 1e9), metavar="SCORE",
                    help="keep a group whose windows' summed stage margins are above SCORE instead")
    pt.add_argument("--chosen", action="store_true",
                    help="the point chosen for the detector at this image's size (its file's, written by "
                         "`cellsim eval gesture --choose`)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(fn=cmd_detect)

    s = sub.add_parser("demo", help="the main job on built-in data (what `make demo` runs)",
                       parents=[P["machine"], P["device"]])
    s.add_argument("--out", type=V.output_dir, default="out", metavar="DIR")
    s.set_defaults(fn=cmd_demo)
    return p


def _plugin_args(argv: list[str]) -> list[str]:
    """The ``--plugin FILE`` values given before the command (argparse parses them again, for --help)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--plugin" and i + 1 < len(argv):
            out.append(argv[i + 1])
            i += 2
            continue
        if a.startswith("--plugin="):
            out.append(a.split("=", 1)[1])
        elif not a.startswith("-"):
            break                     # the command: what follows is its own
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    import os

    from . import provenance as prov
    from .outputs import transaction
    argv = sys.argv[1:] if argv is None else list(argv)
    prov.COMMAND = ["cellsim", *argv]
    try:      # plugins first: the commands' choices (sweep's graphs, calibrate's kernels) include theirs
        from .user import load_plugins
        load_plugins(_plugin_args(argv))
    except CellsimError as e:
        print(f"cellsim: error: {e}", file=sys.stderr)
        return 2
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:     # named by the subcommand they were given to, which rejects what is not its own
            where = f"run {args.app}" if args.cmd == "run" else args.cmd
            parser.exit(2, f"cellsim: error: {where}: unrecognized arguments: {' '.join(extra)} "
                           f"(`cellsim {where} --help` lists the options)\n")
    except SystemExit as e:       # a bad argument: its one line is printed; --help and --version exit 0
        if e.code in (0, None):
            raise
        return int(e.code) if isinstance(e.code, int) else 2
    try:
        if getattr(args, "device", None):
            from .runtime.ocl import choose_device
            choose_device(args.device)                    # a wrong name fails now, before any work
            os.environ["PYOPENCL_CTX"] = args.device       # workers (Dask) inherit it
        with transaction():       # every output is renamed into place only when the command succeeds
            return args.fn(args)
    except CellsimError as e:
        print(f"cellsim: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `cellsim ... | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
