"""``gpis-grasp``: the command line. Thin: it parses, calls the library and writes files.

Subcommands: ``sweep`` (plan a palm-pose grid), ``gpis`` (fit and check a GPIS), ``hands`` (list or
draw the hands), ``tables`` (reproduce the paper's tables and figures), ``validate`` (physics
validation of a sweep's grasps in MuJoCo), ``render`` (pictures of planned grasps). Every bad input exits with
status 2 and a one-line ``error: ...`` message, and nothing partial is written.
"""

from __future__ import annotations

import argparse
import sys
import warnings


def _cache_home() -> str | None:
    """``$XDG_CACHE_HOME/gpis-grasp`` (default ``~/.cache/gpis-grasp``); None when ``GPIS_GRASP_NO_CACHE``
    is set to anything but ``""`` or ``0``."""
    import os
    from pathlib import Path

    if os.environ.get("GPIS_GRASP_NO_CACHE", "") not in ("", "0"):
        return None
    return str(Path(os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")) / "gpis-grasp")


def compilation_cache_dir() -> str | None:
    """Where the CLI keeps JAX's persistent compilation cache: ``$JAX_COMPILATION_CACHE_DIR`` if set,
    else ``$XDG_CACHE_HOME/gpis-grasp/jax`` (default ``~/.cache/gpis-grasp/jax``); None (off) when
    ``GPIS_GRASP_NO_CACHE`` is set to anything but ``""`` or ``0``."""
    import os

    home = _cache_home()
    if home is None:
        return None
    return os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(home, "jax")


def program_cache_dir() -> str | None:
    """Where the CLI keeps traced programs (``planners.program_cache``): ``$GPIS_GRASP_PROGRAM_CACHE_DIR``
    if set; else beside a ``$JAX_COMPILATION_CACHE_DIR`` (``<it>.programs``: a new compilation cache
    starts with no programs either); else ``$XDG_CACHE_HOME/gpis-grasp/programs``. None (off) with
    ``GPIS_GRASP_NO_CACHE``, as the compilation cache."""
    import os

    home = _cache_home()
    if home is None:
        return None
    if os.environ.get("GPIS_GRASP_PROGRAM_CACHE_DIR"):
        return os.environ["GPIS_GRASP_PROGRAM_CACHE_DIR"]
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"].rstrip("/\\") + ".programs"
    return os.path.join(home, "programs")


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for this process (the CLI only; importing the library
    never does): every compilation is stored, however quick or small, so a later process with the
    same hand, object size, batch bucket and static config loads it instead of compiling; and the
    program cache (:func:`program_cache_dir`, ``planners.program_cache``), so that it need not trace
    the planning loop and initial states again either. Returns the compilation cache directory, or
    None when turned off (:func:`compilation_cache_dir`)."""
    from .program_cache import set_directory

    path = compilation_cache_dir()
    set_directory(program_cache_dir())
    if path is None:
        return None
    use_compilation_cache(path)
    return path


def use_compilation_cache(path: str) -> None:
    """Point JAX's persistent compilation cache of this process at ``path``, storing every compilation
    however quick or small (the CLI's cache, :func:`enable_compilation_cache`; the test suite's)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def _add_common(parser):
    parser.add_argument("--config", help="TOML config file (see configs/default.toml; unknown keys are errors) or a "
                        "shipped config's name: paper, thin_walls, fine_surface, table1, table2, table3")
    parser.add_argument("--force", action="store_true", help="overwrite existing result files in --out")


def _distributed(args) -> bool:
    """Start ``jax.distributed`` when asked (``--distributed`` or any of its flags): before any JAX work."""
    if not (args.distributed or args.coordinator or args.num_processes is not None or args.process_id is not None):
        return False
    from .dataset import initialize_distributed

    initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    return True


def cmd_sweep(args) -> int:
    import jax.numpy as jnp

    from gpis_jax.errors import OptionError
    from gpis_jax.files import check_writable

    from .config import apply_overrides, load_config
    from .sweep import SWEEP_FILES, run_sweep, write_sweep

    distributed = _distributed(args)
    if not args.hands or not (args.objects or args.objects_dir):
        raise OptionError("sweep needs --hand and --object (or --objects DIR)")
    config = apply_overrides(load_config(args.config), poses=args.poses, max_steps=args.max_steps, seed=args.seed,
                             samples=args.samples, attempts=args.attempts, retry=args.retry)
    dtype = jnp.float64 if args.float64 else jnp.float32
    if len(args.hands) > 1 or len(args.objects or ()) > 1 or args.objects_dir or args.resume or distributed:
        return _sweep_dataset(args, config, dtype)
    args.hand, args.object = args.hands[0], args.objects[0]
    check_writable(args.out, SWEEP_FILES, args.force)
    validation = None
    if args.validate:  # refuse before planning, not after
        from .validate import VALIDATION_FILES

        validation = _validation_config(args)
        check_writable(args.out, VALIDATION_FILES, args.force)
    sweep = run_sweep(args.hand, args.object, config, method=args.method, scale=args.scale, name=args.name,
                      dtype=dtype, progress=not args.quiet, devices=args.devices, chunk=args.chunk)
    paths = write_sweep(sweep, args.out, force=args.force)
    summary = sweep.summary
    starts = ""
    if summary.get("attempts", 1) > 1:
        rows = summary["timing"]["rows_planned"]
        starts = (f", up to {summary['attempts']} starts each, {rows} planned" if summary["timing"].get("retry") == "failed"
                  else f", {summary['attempts']} starts each")
    print(f"{summary['hand']['name']} x {summary['object']['name']} ({summary['method']}, {summary['poses']} poses{starts}): "
          f"feasible {100 * summary['feasible_rate']:.2f}% (converged {100 * summary['converged_rate']:.2f}%, "
          f"+collision-free {100 * summary['collision_free_rate']:.2f}%, +self-collision-free "
          f"{100 * summary['self_collision_free_rate']:.2f}%, +force closure {100 * summary['force_closure_rate']:.2f}%), "
          f"median steps (converged) {summary['steps_converged'].get('median', float('nan'))}, "
          f"{summary['timing']['wall_s_plan_without_compile']:.2f} s planning + {summary['timing']['compile_s']:.2f} s compile")
    for path in paths:
        print(f"wrote {path}")
    if validation is not None:
        _run_validation(args.out, validation, args)
    return 0


def _sweep_dataset(args, config, dtype) -> int:
    """Several hands or objects (or ``--resume``, or several processes): ``planners.dataset``."""
    from gpis_jax.errors import OptionError

    from .dataset import dataset_objects, run_dataset

    for flag, value in (("--name", args.name), ("--validate", args.validate or None)):
        if value is not None:
            raise OptionError(f"{flag} works on a single --hand/--object sweep only (a dataset names each object "
                              "after its file; validate a pair with gpis-grasp validate --in OUT/HAND/OBJECT)")
    objects = dataset_objects(args.objects or (), args.objects_dir)
    summary = run_dataset(args.hands, objects, config, args.out, method=args.method, devices=args.devices,
                          chunk=args.chunk, resume=args.resume, force=args.force, scale=args.scale, dtype=dtype,
                          progress=not args.quiet)
    if "pairs" not in summary:  # a process other than 0: its own part is written
        print(f"process {summary['process']}: planned {len(summary['planned'])} pairs; process 0 writes the summary")
        return 2 if summary["failed"] else 0
    overall = summary["overall"] or {}
    print(f"{len(summary['pairs'])} (hand, object) pairs, {overall.get('poses', 0)} poses: feasible "
          f"{100 * (overall.get('feasible_rate') or 0):.2f}% (converged {100 * (overall.get('converged_rate') or 0):.2f}%)")
    for hand, entry in summary["by_hand"].items():
        print(f"  {hand}: feasible {100 * entry['feasible_rate']:.2f}% over {entry['pairs']} objects")
    print(f"wrote {args.out}/summary.json, summary.md, grasps.csv and {args.out}/<hand>/<object>/")
    for item in summary["failed"]:
        print(f"error: {item['hand']} x {item['object']} ({item['spec']}): {item['error']}", file=sys.stderr)
    return 2 if summary["failed"] else 0


def cmd_gpis(args) -> int:
    from gpis_jax.report import GPIS_FILES, gpis_report, write_gpis_report

    from gpis_jax.files import check_writable

    from .config import apply_overrides, load_config

    config = apply_overrides(load_config(args.config), seed=args.seed, samples=args.samples)
    check_writable(args.out, GPIS_FILES, args.force)
    report = gpis_report(args.object, config.gpis, scale=args.scale, resolution=args.resolution, name=args.name)
    for path in write_gpis_report(report, args.out, force=args.force):
        print(f"wrote {path}")
    f = report.summary["fidelity"]
    print(f"{report.summary['object']}: condition {report.summary['fit']['condition_number']:.3g}, "
          f"|l| mean {f['distance_mm_mean']:.2f} mm / max {f['distance_mm_max']:.2f} mm, "
          f"normal error mean {f['normal_error_deg_mean']:.2f} deg / max {f['normal_error_deg_max']:.2f} deg, "
          f"zero level off the surface by > {1e3 * f['phantom_m']:g} mm: {100 * f['phantom_area_share']:.1f} % of its area")
    return 0


def cmd_hands(args) -> int:
    if args.action == "show":  # before anything imports mujoco (hands.gl_backend)
        from hands.gl_backend import choose_gl_backend

        choose_gl_backend()
    from hands.kinematics import describe_hand, load_hand
    from hands.spec import builtin_hands

    if args.action == "show":
        if not args.name:
            raise SystemExit("error: hands show needs a hand NAME or SPEC path")
        from hands.render import render_hand

        hand = load_hand(args.name)
        out = args.out or f"{hand.name}.png"
        from pathlib import Path

        from gpis_jax.files import check_writable

        check_writable(Path(out).parent, [Path(out).name], args.force)  # exists, or cannot be written
        backend = render_hand(hand, out)
        print(f"wrote {out} ({backend})")
        return 0
    names = [args.name] if args.name else list(builtin_hands())
    for name in names:
        info = describe_hand(load_hand(name))
        fingers = ", ".join(f"{f['name']}({len(f['joints'])})" for f in info["fingers"])
        print(f"{info['name']:10s} dof={info['dof']:2d} fingers: {fingers}")
    return 0


def cmd_tables(args) -> int:
    from .tables import check_tables_writable, compute_tables, table_configs, write_tables, PAPER_OBJECTS

    check_tables_writable(args.out, args.force)
    configs = table_configs(args.config, poses=args.poses, max_steps=args.max_steps, samples=args.samples)
    validation = _validation_config(args) if args.validate else None  # a bad [validation] fails before planning
    tables = compute_tables(args.objects or PAPER_OBJECTS, configs, progress=not args.quiet,
                            validate=validation, validate_limit=args.limit)
    write_tables(tables, args.out, force=args.force)
    print(tables.markdown)
    return 0


def _validation_config(args):
    import dataclasses

    from .config import load_config

    config = load_config(args.config).validation
    overrides = {key: value for key, value in (("tests", getattr(args, "tests", None)),
                                               ("grasps", getattr(args, "grasps", None)),
                                               ("backend", getattr(args, "backend", None)),
                                               ("threads", getattr(args, "threads", None))) if value is not None}
    config = dataclasses.replace(config, **overrides)
    config.validate("validation")
    return config


def _run_validation(sweep_dir, config, args) -> None:
    from .validate import validate_sweep, write_validation

    run = validate_sweep(sweep_dir, config, limit=getattr(args, "limit", None), hand_spec=getattr(args, "hand_spec", None),
                         scale=getattr(args, "scale", None), progress=not args.quiet)
    paths = write_validation(run, sweep_dir, force=args.force)
    document = run.document
    feasible, converged = document["by_group"]["feasible"], document["by_group"]["converged"]

    def share(group, key):
        value = group[key]
        return "-" if value is None else f"{100 * value:.1f}%"

    print(f"{document['hand']['name']} x {document['object']['name']}: {document['validated']} grasps validated "
          f"({', '.join(document['tests'])}) in {document['timing']['wall_s']:.1f} s "
          f"({document['timing']['grasps_per_s']:.2f} grasps/s, {document['timing']['backend']}, "
          f"{document['timing']['threads']} thread(s)); held among feasible {share(feasible, 'held_rate')} "
          f"(A lift {share(feasible, 'held_lift_rate')}, B push {share(feasible, 'held_push_rate')}; "
          f"{feasible['validated']} grasps), among converged {share(converged, 'held_rate')} "
          f"({converged['validated']} grasps); outcomes {document['by_group']['validated']['outcomes']}")
    for path in paths:
        print(f"wrote {path}")


def cmd_validate(args) -> int:
    from gpis_jax.files import check_writable

    from .validate import VALIDATION_FILES

    config = _validation_config(args)
    check_writable(args.input, VALIDATION_FILES, args.force)
    _run_validation(args.input, config, args)
    return 0


def cmd_render(args) -> int:
    from hands.gl_backend import choose_gl_backend

    choose_gl_backend()  # before anything imports mujoco
    from .pictures import check_video_writable, render_grasps, render_video

    if args.video:  # a missing encoder, a bad suffix or an existing file: refused before any work
        check_video_writable(args.video, args.force, args.video_frame_s)
    path, backend, chosen = render_grasps(args.input, args.out, index=args.index, best=args.best,
                                          hand_spec=args.hand_spec, scale=args.scale, backend=args.backend,
                                          force=args.force)
    print(f"wrote {path} ({backend}; poses {', '.join(str(int(k)) for k in chosen)})")
    if args.video:
        video = render_video(args.input, args.video, index=int(chosen[0]), frame_s=args.video_frame_s,
                             hand_spec=args.hand_spec, scale=args.scale, backend=args.backend, force=args.force)
        print(f"wrote {video.path} ({video.backend}; pose {video.index}, {video.frames} frames, "
              f"{video.test}: {video.outcome})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gpis-grasp", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    sweep = commands.add_parser("sweep", help="plan grasps from a grid of initial palm poses")
    sweep.add_argument("--hand", action="append", dest="hands", metavar="HAND",
                       help="built-in hand (dora, allegro, leap) or a spec TOML path; repeat for several hands")
    sweep.add_argument("--object", action="append", dest="objects", metavar="OBJECT",
                       help="built-in object (teacan, mustard_bottle, banana, sphere, box) or a mesh/cloud path; "
                            "repeat for several objects")
    sweep.add_argument("--objects", dest="objects_dir", metavar="DIR", default=None,
                       help="every mesh/cloud file under DIR (recursively) is an object of a dataset sweep")
    sweep.add_argument("--devices", type=int, default=None, help="local devices the poses are split over (default: all)")
    sweep.add_argument("--chunk", type=int, default=None,
                       help="poses per device per batch (default: as many as fit in free device memory)")
    sweep.add_argument("--resume", action="store_true",
                       help="dataset sweep: skip (hand, object) pairs whose files exist from the same config")
    sweep.add_argument("--distributed", action="store_true",
                       help="several processes/hosts: jax.distributed.initialize() from the environment (SLURM, ...)")
    sweep.add_argument("--coordinator", default=None, help="jax.distributed coordinator HOST:PORT (implies --distributed)")
    sweep.add_argument("--num-processes", type=int, default=None, help="jax.distributed process count")
    sweep.add_argument("--process-id", type=int, default=None, help="jax.distributed id of this process")
    sweep.add_argument("--poses", type=int, default=None, help="number of initial palm poses (a perfect square; default 400)")
    sweep.add_argument("--seed", type=int, default=None, help="seed of the surface sampling (default: config)")
    sweep.add_argument("--scale", type=float, default=None, help="multiply object coordinates (e.g. 0.001 for mm files)")
    sweep.add_argument("--samples", type=int, default=None, help="GPIS surface samples (default: [gpis] num_samples = 60)")
    sweep.add_argument("--name", default=None, help="object name in the results (default: the file stem, or its folder for generic stems)")
    sweep.add_argument("--method", choices=("attractor", "baseline"), default="attractor")
    sweep.add_argument("--max-steps", type=int, default=None, help="override [planner] max_steps")
    sweep.add_argument("--attempts", type=int, default=None, help="starts per grid pose, palm rolls (default: [grid] attempts = 16; 1: the paper)")
    sweep.add_argument("--retry", default=None, help="which attempts plan: all, failed (only poses without a feasible grasp yet) or auto (default: [grid] retry)")
    sweep.add_argument("--float64", action="store_true", help="plan in float64 (default float32)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--validate", action="store_true", help="validate the grasps in MuJoCo physics right after planning (gpis-grasp validate)")
    sweep.add_argument("--out", required=True, help="output directory")
    _add_common(sweep)
    sweep.set_defaults(run=cmd_sweep)

    gpis = commands.add_parser("gpis", help="fit a GPIS to an object and report its fidelity")
    gpis.add_argument("--object", required=True)
    gpis.add_argument("--seed", type=int, default=None)
    gpis.add_argument("--scale", type=float, default=None)
    gpis.add_argument("--samples", type=int, default=None, help="GPIS surface samples (default: [gpis] num_samples = 60)")
    gpis.add_argument("--name", default=None, help="object name in the report (default: the file stem, or its folder for generic stems)")
    gpis.add_argument("--resolution", type=int, default=64, help="marching-cubes grid size")
    gpis.add_argument("--out", required=True)
    _add_common(gpis)
    gpis.set_defaults(run=cmd_gpis)

    hands = commands.add_parser("hands", help="list the hands, or draw one (hands show NAME --out F.png)")
    hands.add_argument("action", nargs="?", choices=("list", "show"), default="list")
    hands.add_argument("name", nargs="?", help="hand name or spec path")
    hands.add_argument("--hand", dest="name_option", help="same as NAME")
    hands.add_argument("--out")
    hands.add_argument("--force", action="store_true")
    hands.set_defaults(run=cmd_hands)

    tables = commands.add_parser("tables", help="reproduce Tables I-III and Figs. 3, 8-10")
    tables.add_argument("--poses", type=int, default=None, help="poses per sweep (a perfect square; default 400)")
    tables.add_argument("--object", action="append", dest="objects", help="object name or path (repeatable; default: the paper's three)")
    tables.add_argument("--max-steps", type=int, default=None)
    tables.add_argument("--samples", type=int, default=None, help="GPIS surface samples of every run (default: the configs')")
    tables.add_argument("--quiet", action="store_true")
    tables.add_argument("--validate", action="store_true",
                        help="also validate each run's feasible grasps in MuJoCo physics: adds 'held in physics "
                             "(test A / test B), share of feasible' (costs a validation per run)")
    tables.add_argument("--tests", default=None, help="with --validate: comma-separated lift (test A), push (test B); "
                                                      "default: [validation] tests")
    tables.add_argument("--limit", type=int, default=None, help="with --validate: at most N feasible grasps per run, spread evenly over its poses")
    tables.add_argument("--out", required=True)
    _add_common(tables)
    tables.set_defaults(run=cmd_tables)

    validate = commands.add_parser("validate", help="validate a sweep's grasps in MuJoCo physics (lift, six-direction push)")
    validate.add_argument("--in", dest="input", required=True, help="a sweep directory (results.json, grasps.npz)")
    validate.add_argument("--tests", default=None, help="comma-separated: lift (test A), push (test B); default: [validation] tests")
    validate.add_argument("--grasps", choices=("feasible", "converged", "feasible_or_converged", "all"), default=None,
                          help="which poses to validate (default: [validation] grasps = feasible_or_converged)")
    validate.add_argument("--limit", type=int, default=None, help="validate at most N of the selected poses, spread evenly over the pose order")
    validate.add_argument("--backend", choices=("rollout", "loop", "mjx"), default=None,
                          help="mujoco.rollout (threaded), a Python loop, or MuJoCo MJX on the JAX device")
    validate.add_argument("--threads", type=int, default=None, help="rollout threads (default: every core)")
    validate.add_argument("--hand", dest="hand_spec", default=None, help="hand spec TOML (for a sweep of a user hand)")
    validate.add_argument("--scale", type=float, default=None, help="the sweep's --scale, if it had one")
    validate.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_common(validate)
    validate.set_defaults(run=cmd_validate)

    render = commands.add_parser("render", help="draw planned grasps of a sweep (hand, object, contacts, normals) as a PNG")
    render.add_argument("--in", dest="input", required=True, help="a sweep directory")
    picked = render.add_mutually_exclusive_group(required=True)
    picked.add_argument("--index", type=int, help="the pose index to draw")
    picked.add_argument("--best", type=int, help="draw the N best feasible grasps (by quality), tiled")
    render.add_argument("--out", required=True, help="output PNG file")
    render.add_argument("--backend", choices=("auto", "mujoco", "matplotlib"), default="auto",
                        help="MuJoCo offscreen rendering or the matplotlib drawing (auto: MuJoCo if GL works)")
    render.add_argument("--hand", dest="hand_spec", default=None, help="hand spec TOML (for a sweep of a user hand)")
    render.add_argument("--scale", type=float, default=None, help="the sweep's --scale, if it had one")
    render.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    render.add_argument("--video", default=None,
                        help="also a video of the (first) drawn grasp's validation rollout (approach, close, lift): "
                             ".mp4 (needs imageio-ffmpeg) or .gif")
    render.add_argument("--video-frame-s", type=float, default=None,
                        help="simulated seconds per video frame (default: the validation's check_s, 0.25)")
    render.set_defaults(run=cmd_render)
    return parser


def main(argv=None) -> int:
    from hands.gl_backend import guard_user_setting

    guard_user_setting()  # before anything imports mujoco
    from gpis_jax.errors import GraspInputError

    args = build_parser().parse_args(argv)
    enable_compilation_cache()  # after parsing: --help and bad arguments stay instant
    if getattr(args, "name_option", None):
        args.name = args.name_option
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Failed to import.*")
            return args.run(args)
    except GraspInputError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except FileNotFoundError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
