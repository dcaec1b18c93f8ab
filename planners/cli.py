"""``gpis-grasp``: the command line. Thin: it parses, calls the library and writes files.

Subcommands: ``sweep`` (plan a palm-pose grid), ``gpis`` (fit and check a GPIS), ``hands`` (list or
draw the hands), ``tables`` (reproduce the paper's tables and figures). Every bad input exits with
status 2 and a one-line ``error: ...`` message, and nothing partial is written.
"""

from __future__ import annotations

import argparse
import sys
import warnings


def _add_common(parser):
    parser.add_argument("--config", help="TOML config file (see configs/default.toml); unknown keys are errors")
    parser.add_argument("--force", action="store_true", help="overwrite existing result files in --out")


def cmd_sweep(args) -> int:
    import jax.numpy as jnp

    from gpis_jax.files import check_writable

    from .config import apply_overrides, load_config
    from .sweep import SWEEP_FILES, run_sweep, write_sweep

    config = apply_overrides(load_config(args.config), poses=args.poses, max_steps=args.max_steps, seed=args.seed)
    check_writable(args.out, SWEEP_FILES, args.force)
    dtype = jnp.float64 if args.float64 else jnp.float32
    sweep = run_sweep(args.hand, args.object, config, method=args.method, scale=args.scale, dtype=dtype,
                      progress=not args.quiet)
    paths = write_sweep(sweep, args.out, force=args.force)
    summary = sweep.summary
    print(f"{summary['hand']['name']} x {summary['object']['name']} ({summary['method']}, {summary['poses']} poses): "
          f"feasible {100 * summary['feasible_rate']:.2f}% (converged {100 * summary['converged_rate']:.2f}%, "
          f"+collision-free {100 * summary['collision_free_rate']:.2f}%, +self-collision-free "
          f"{100 * summary['self_collision_free_rate']:.2f}%, +force closure {100 * summary['force_closure_rate']:.2f}%), "
          f"median steps (converged) {summary['steps_converged'].get('median', float('nan'))}, "
          f"{summary['timing']['wall_s_plan_without_compile']:.2f} s planning + {summary['timing']['compile_s']:.2f} s compile")
    for path in paths:
        print(f"wrote {path}")
    return 0


def cmd_gpis(args) -> int:
    from gpis_jax.report import GPIS_FILES, gpis_report, write_gpis_report

    from gpis_jax.files import check_writable

    from .config import apply_overrides, load_config

    config = apply_overrides(load_config(args.config), seed=args.seed)
    check_writable(args.out, GPIS_FILES, args.force)
    report = gpis_report(args.object, config.gpis, scale=args.scale, resolution=args.resolution)
    for path in write_gpis_report(report, args.out, force=args.force):
        print(f"wrote {path}")
    f = report.summary["fidelity"]
    print(f"{report.summary['object']}: condition {report.summary['fit']['condition_number']:.3g}, "
          f"|l| mean {f['distance_mm_mean']:.2f} mm / max {f['distance_mm_max']:.2f} mm, "
          f"normal error mean {f['normal_error_deg_mean']:.2f} deg / max {f['normal_error_deg_max']:.2f} deg")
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

        if Path(out).exists() and not args.force:
            from gpis_jax.errors import ResultExistsError

            raise ResultExistsError(f"{out} exists; pass --force to overwrite")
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
    configs = table_configs(args.config, poses=args.poses, max_steps=args.max_steps)
    tables = compute_tables(args.objects or PAPER_OBJECTS, configs, progress=not args.quiet)
    write_tables(tables, args.out, force=args.force)
    print(tables.markdown)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gpis-grasp", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    sweep = commands.add_parser("sweep", help="plan grasps from a grid of initial palm poses")
    sweep.add_argument("--hand", required=True, help="built-in hand (dora, allegro, leap) or a spec TOML path")
    sweep.add_argument("--object", required=True, help="built-in object (teacan, mustard_bottle, banana, sphere, box) or a mesh/cloud path")
    sweep.add_argument("--poses", type=int, default=None, help="number of initial palm poses (a perfect square; default 400)")
    sweep.add_argument("--seed", type=int, default=None, help="seed of the surface sampling (default: config)")
    sweep.add_argument("--scale", type=float, default=None, help="multiply object coordinates (e.g. 0.001 for mm files)")
    sweep.add_argument("--method", choices=("attractor", "baseline"), default="attractor")
    sweep.add_argument("--max-steps", type=int, default=None, help="override [planner] max_steps")
    sweep.add_argument("--float64", action="store_true", help="plan in float64 (default float32)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--out", required=True, help="output directory")
    _add_common(sweep)
    sweep.set_defaults(run=cmd_sweep)

    gpis = commands.add_parser("gpis", help="fit a GPIS to an object and report its fidelity")
    gpis.add_argument("--object", required=True)
    gpis.add_argument("--seed", type=int, default=None)
    gpis.add_argument("--scale", type=float, default=None)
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
    tables.add_argument("--quiet", action="store_true")
    tables.add_argument("--out", required=True)
    _add_common(tables)
    tables.set_defaults(run=cmd_tables)
    return parser


def main(argv=None) -> int:
    from hands.gl_backend import guard_user_setting

    guard_user_setting()  # before anything imports mujoco
    from gpis_jax.errors import GraspInputError

    args = build_parser().parse_args(argv)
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
