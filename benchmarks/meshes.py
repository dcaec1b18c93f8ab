"""Scan-like meshes: loader path and GPIS fidelity on procedural bowls and mugs (issue 12's targets).

    python benchmarks/meshes.py [--samples 60,150,300] [--normal-weights 0,0.1]
        [--normal-targets unit,thickness] [--shapes bowl,mug] [--sweep-poses 0] [--out FILE.json]

For each procedural shape (``gpis_jax.procedural``: a thin-walled bowl, a mug with a handle) and each
variant of its file (``clean``; ``slivers``: 24 zero-volume sliver pairs added; ``off_centre``: the
slivers mesh moved 0.65 m off the origin; ``millimetre``: the slivers mesh written in mm and loaded
with ``scale=0.001``), written as ``<shape>/<variant>/nontextured.stl`` the way dataset layouts name
files, it loads the file as ``gpis-grasp`` does, fits the GPIS at each ``--samples`` count and
each ``--normal-weights`` value (``[gpis] sample_normal_weight``: 0, the default, is plain
farthest-point sampling; 0.1 samples both sides of thin walls) and each ``--normal-targets`` value
(``[gpis] normal_targets``: ``unit``, the default, is the paper's Eq. 10; ``thickness``, the
``configs/thin_walls.toml`` value, fits walls thinner than the sample spacing by a parabola across
them, ``gpis_jax.gpis.normal_scales``) and measures it at 2,000 held-out surface samples
(``gpis_jax.fidelity.fidelity_guard``, the same as ``gpis-grasp gpis`` and every sweep). Rows:
shape, variant, samples, normal weight and targets, the object name, the loader
path (``closed`` / ``open`` / ``visibility``) and what cleaning removed, mean and max normal error
(deg) and distance (mm), whether the fidelity guard passed, the load + sample + fit time (s). The
built-in convex shapes (sphere, box,
teacan), exported and reloaded the same way, give the convex reference at ``--convex-samples``
(default 60 and 100). ``--samplings farthest,residual`` fits every row with each ``[gpis] sampling``
rule (``gpis_jax/residual_samples.py``).

``--sweep-poses N`` (a perfect square, 0 to skip) adds sweeps of N poses on every shape, clean and
with slivers, for each of ``--sweep-hands`` (default dora) (``planners.sweep.run_sweep``;
``--sweep-samples`` GPIS points, default 150, sampled with ``--sweep-normal-weight``, default 0.1,
fitted with ``--sweep-normal-targets``, default thin_walls' value),
with each variant's rate at every level.

Writes ``benchmarks/results/meshes-<device>-<date>.json`` unless ``--out`` is given.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # from a checkout: benchmarks.* importable

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # fidelity in float64, as the tests measure it

from benchmarks.harness import parse_list, print_row, write_results  # noqa: E402
from gpis_jax import gpis as gp  # noqa: E402
from gpis_jax import procedural  # noqa: E402
from gpis_jax.fidelity import fidelity_guard  # noqa: E402
from gpis_jax.objects import make_object  # noqa: E402
from gpis_jax.pipeline import fit_object  # noqa: E402
from planners.config import load_config  # noqa: E402

VARIANTS = ("clean", "slivers", "off_centre", "millimetre")
CONVEX = ("sphere", "box", "teacan")
THIN_WALLS_TARGETS = load_config("thin_walls").gpis.normal_targets
COLUMNS = (("shape", "6s"), ("variant", "10s"), ("samples", "4d"), ("sampling", "8s"), ("normal_weight", "4.2f"),
           ("normal_targets", "9s"),
           ("loader_path", "10s"),
           ("normal_error_deg_mean", "6.2f"), ("normal_error_deg_max", "7.2f"), ("distance_mm_mean", "6.3f"),
           ("distance_mm_max", "6.2f"), ("within_thresholds", "1d"), ("fit_s", "5.2f"))


def write_variants(shape: procedural.ProceduralShape, folder: Path) -> dict:
    """Write every variant of ``shape`` under ``folder``; returns variant -> (path, scale)."""
    slivers = procedural.add_sliver_pairs(shape.mesh, count=24, seed=0)
    meshes = {"clean": shape.mesh, "slivers": slivers, "off_centre": procedural.off_centre(slivers)}
    out = {}
    for variant in VARIANTS:
        path = folder / shape.name / variant / "nontextured.stl"
        path.parent.mkdir(parents=True)
        if variant == "millimetre":
            procedural.export_millimetres(slivers, path)
            out[variant] = (path, 0.001)
        else:
            meshes[variant].export(path)
            out[variant] = (path, None)
    return out


def measure(path: Path, scale, samples: int, normal_weight: float = 0.0, interior: str = "deepest",
            normal_targets: str = "unit", sampling: str = "farthest") -> dict:
    """Load + fit ``path`` at ``samples`` points; the fidelity guard's numbers and the loader facts."""
    config = gp.GPISConfig(num_samples=samples, sample_normal_weight=normal_weight, interior=interior,
                           normal_targets=normal_targets, sampling=sampling)
    started = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fitted = fit_object(str(path), config, scale=scale)
        fit_s = time.perf_counter() - started
        check = fidelity_guard(fitted.model, fitted.source, config)
    report = fitted.source.loader_report or {}
    cleaning = report.get("cleaning", {})
    return {"name": fitted.source.name, "loader_path": fitted.source.loader_path,
            "faces": int(len(fitted.source.mesh.faces)),
            "removed_sliver_faces": cleaning.get("sliver_faces", 0),
            "removed_degenerate_faces": cleaning.get("degenerate_faces", 0),
            **{key: check[key] for key in ("normal_error_deg_mean", "normal_error_deg_max", "distance_mm_mean",
                                           "distance_mm_max", "within_thresholds", "suggested_samples")},
            "fit_s": fit_s, "warnings": [str(w.message) for w in caught]}


def sweep_rows(shape: str, paths: dict, hands: list, poses: int, samples: int, normal_weight: float,
               interior: str = "deepest", normal_targets: str = "unit") -> list[dict]:
    """One sweep per hand and per variant (clean, slivers) of ``shape``: the rate of every level."""
    import dataclasses

    from planners.config import Config, apply_overrides
    from planners.sweep import run_sweep

    config = apply_overrides(Config(), poses=poses, samples=samples)
    config = config.replace(gpis=dataclasses.replace(config.gpis, sample_normal_weight=normal_weight, interior=interior,
                                                     normal_targets=normal_targets))
    rows = []
    for hand in hands:
        for variant in ("clean", "slivers"):
            path, scale = paths[variant]
            started = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                summary = run_sweep(hand, str(path), config, scale=scale, progress=False).summary
            rows.append({"hand": hand, "object": shape, "variant": variant, "poses": poses, "samples": samples,
                         "normal_weight": normal_weight, "interior": interior, "normal_targets": normal_targets,
                         "gpis_normal_error_deg_mean": summary["gpis_fidelity"]["normal_error_deg_mean"],
                         **{key: summary[key] for key in ("converged_rate", "collision_free_rate", "self_collision_free_rate",
                                                          "force_closure_rate", "feasible_rate")},
                         "wall_s": time.perf_counter() - started})
            print(f"sweep {hand} x {shape} ({variant}, {poses} poses, {samples} samples): feasible "
                  f"{summary['feasible_rate']:.4f} converged {summary['converged_rate']:.4f} ({rows[-1]['wall_s']:.0f} s)",
                  flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", default="60,150,300", help="comma-separated GPIS sample counts")
    parser.add_argument("--normal-weights", default="0,0.1", help="comma-separated [gpis] sample_normal_weight values")
    parser.add_argument("--normal-targets", default=f"unit,{THIN_WALLS_TARGETS}",
                        help="comma-separated [gpis] normal_targets values (default: the paper's and thin_walls')")
    parser.add_argument("--shapes", default="bowl,mug", help=f"comma-separated: {', '.join(procedural.PROCEDURAL_SHAPES)}")
    parser.add_argument("--convex", default=",".join(CONVEX), help="built-in convex references (empty: none)")
    parser.add_argument("--convex-samples", default="60,100", help="comma-separated GPIS sample counts of those")
    parser.add_argument("--samplings", default="farthest", help=f"comma-separated [gpis] sampling values: {', '.join(gp.SAMPLINGS)}")
    parser.add_argument("--sweep-poses", type=int, default=0, help="sweeps of this many poses on every shape (0: none)")
    parser.add_argument("--sweep-hands", default="dora", help="comma-separated hands of those sweeps")
    parser.add_argument("--sweep-samples", type=int, default=150, help="GPIS samples of those sweeps")
    parser.add_argument("--sweep-normal-weight", type=float, default=0.1, help="[gpis] sample_normal_weight of those sweeps")
    parser.add_argument("--sweep-normal-targets", default=THIN_WALLS_TARGETS, choices=list(gp.NORMAL_TARGETS),
                        help="[gpis] normal_targets of those sweeps (default: thin_walls')")
    parser.add_argument("--interior", default=gp.GPISConfig().interior, choices=["centre", "deepest", "medial"],
                        help="[gpis] interior of every fit and sweep (default: the config's)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    counts = parse_list(args.samples, int)
    weights = parse_list(args.normal_weights, float)
    targets = parse_list(args.normal_targets)
    samplings = parse_list(args.samplings)
    rows, sweeps = [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        shape_paths = {}
        for name in parse_list(args.shapes):
            built = time.perf_counter()
            shape = procedural.procedural_shape(name)
            print(f"{name}: {len(shape.mesh.faces)} faces, wall {1e3 * shape.thickness:.1f} mm, built in "
                  f"{time.perf_counter() - built:.1f} s", flush=True)
            paths = write_variants(shape, folder)
            shape_paths[name] = paths
            for variant, (path, scale) in paths.items():
                for weight, target, samples, sampling in itertools.product(weights, targets, counts, samplings):
                    rows.append({"shape": name, "variant": variant, "samples": samples, "sampling": sampling,
                                 "normal_weight": weight, "normal_targets": target, "interior": args.interior,
                                 **measure(path, scale, samples, weight, args.interior, target, sampling)})
                    print_row(rows[-1], COLUMNS)
        for name in parse_list(args.convex):
            path = folder / "convex" / name / "model.stl"
            path.parent.mkdir(parents=True)
            make_object(name).export(path)
            for weight, target, samples, sampling in itertools.product(weights, targets, parse_list(args.convex_samples, int),
                                                                       samplings):
                rows.append({"shape": name, "variant": "clean", "samples": samples, "sampling": sampling,
                             "normal_weight": weight, "normal_targets": target, "interior": args.interior,
                             **measure(path, None, samples, weight, args.interior, target, sampling)})
                print_row(rows[-1], COLUMNS)
        if args.sweep_poses:
            for name, paths in shape_paths.items():
                sweeps += sweep_rows(name, paths, parse_list(args.sweep_hands), args.sweep_poses, args.sweep_samples,
                                     args.sweep_normal_weight, args.interior, args.sweep_normal_targets)
    device = jax.default_backend()
    out = args.out or f"benchmarks/results/meshes-{device}-{datetime.date.today().isoformat()}.json"
    settings = {"samples": counts, "normal_weights": weights, "normal_targets": targets, "samplings": samplings,
                "convex_samples": parse_list(args.convex_samples, int), "shapes": parse_list(args.shapes),
                "variants": list(VARIANTS),
                "convex": parse_list(args.convex), "held_out_points": gp.GPISConfig().fidelity_points,
                "sliver_pairs": 24, "sweep_poses": args.sweep_poses, "sweep_samples": args.sweep_samples,
                "sweep_normal_weight": args.sweep_normal_weight, "sweep_normal_targets": args.sweep_normal_targets,
                "sweep_hands": parse_list(args.sweep_hands), "interior": args.interior}
    write_results(out, "procedural scan-like meshes: loader path and GPIS fidelity", settings, rows, sweeps=sweeps)


if __name__ == "__main__":
    main()
