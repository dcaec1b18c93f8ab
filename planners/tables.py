"""The paper's Tables I-III and Figs. 3, 8-10: compute (:func:`compute_tables`), then write (:func:`write_tables`).

Runs (each once, shared between tables when their configs agree):
- Table I: attractor planner, ``dora`` and ``allegro``, on each object (``configs/table1.toml``);
- Table II: baseline vs attractor planner on the 3-finger hand (``configs/table2.toml``);
- Table III: mean Ferrari-Canny quality of the feasible grasps, CoF 0.6 (``configs/table3.toml``).
Opt-in (``compute_tables(..., validate=ValidationConfig(...))``, it costs a physics validation of every
run): each distinct run's feasible grasps validated in MuJoCo (:mod:`planners.validate`), and the share
of them held in test A (lift) and test B (six pushes): "held in physics (test A / test B), share of
feasible", beside Table I and in the per-run table. Without it the tables are exactly as before.
:func:`write_tables` writes ``DIR/tables.md``, ``DIR/tables.json``, per-run sweep files under
``DIR/runs/`` (with ``validation.json`` / ``validation.npz`` when validated), and ``DIR/fig3_<object>.png``,
``DIR/fig8.png``, ``DIR/fig9.png``, ``DIR/fig10.png``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import NamedTuple

from gpis_jax import files
from gpis_jax.errors import ValidationError
from gpis_jax.objects import object_name

from .config import Config, ValidationConfig, apply_overrides, load_config, paper_method, shipped_config
from .sweep import SWEEP_FILES, Sweep, run_sweep, write_sweep

PAPER_OBJECTS = ("teacan", "mustard_bottle", "banana")
PAPER = {
    "table1": {"dora": {"teacan": 0.3925, "mustard_bottle": 0.415, "banana": 0.625},
               "allegro": {"teacan": 0.2025, "mustard_bottle": 0.105, "banana": 0.3275}},
    "table2": {"baseline": {"teacan": 0.205, "mustard_bottle": 0.02, "banana": 0.4825},
               "attractor": {"teacan": 0.3925, "mustard_bottle": 0.415, "banana": 0.625}},
    "table3": {"baseline": {"teacan": 0.094578, "mustard_bottle": 0.004929, "banana": 0.10446},
               "attractor": {"teacan": 0.272625, "mustard_bottle": 0.201174, "banana": 0.168635}},
}
TABLE_NAMES = ("table1", "table2", "table3")
TABLE_FILES = ("tables.md", "tables.json")
ROW_NAMES = {"dora": "Dora-like (3 fingers, 8 DoF)", "allegro": "Allegro (16 DoF)", "baseline": "Baseline",
             "attractor": "Proposed"}
VARIANTS = ("paper", "improved")  # the paper's method (configs/paper.toml) and ours (the defaults)


class Tables(NamedTuple):
    """What :func:`compute_tables` returns: payload (the ``tables.json`` dict), markdown (``tables.md``),
    runs (run name -> :class:`~planners.sweep.Sweep`), labels (object labels, in order), configs, and
    validations (run name -> :class:`~planners.validate.ValidationRun`; empty unless validated)."""

    payload: dict
    markdown: str
    runs: dict
    labels: tuple
    configs: dict
    validations: dict | None = None


def table_configs(config_path=None, *, poses: int | None = None, max_steps: int | None = None,
                  samples: int | None = None) -> dict:
    """The config of each table: ``config_path`` for all of them if given, else the shipped
    ``configs/table{1,2,3}.toml`` (a missing one is an error); then the overrides (``samples``:
    ``[gpis] num_samples``)."""
    configs = {}
    for name in TABLE_NAMES:
        if config_path is not None:
            config = load_config(config_path)
        else:
            config = load_config(shipped_config(name))  # a missing one is a ConfigError
        configs[name] = apply_overrides(config, poses=poses, max_steps=max_steps, samples=samples)
    return configs


def run_name(hand: str, obj: str, method: str, variant: str = "improved") -> str:
    return f"{hand}_{object_name(obj)}_{method}" + ("" if method == "baseline" else f"_{variant}")


def _row(ours: dict, paper: dict | None, fmt) -> list[str]:
    cells = []
    for obj, value in ours.items():
        reference = None if paper is None else paper.get(obj)
        if reference is None:
            cells.append(f"{fmt(value)}")
        else:
            cells.append(f"{fmt(value)} (paper {fmt(reference)}, {'+' if value >= reference else ''}{fmt(value - reference)})")
    return cells


def _markdown_table(title, objects, rows, fmt):
    lines = [f"### {title}", "", "| | " + " | ".join(objects) + " |", "|---" * (len(objects) + 1) + "|"]
    for label, ours, paper in rows:
        lines.append(f"| {label} | " + " | ".join(_row(ours, paper, fmt)) + " |")
    return "\n".join(lines) + "\n"


def _percent(value):
    return f"{100 * value:.2f}%"


def _quality(value):
    return f"{value:.4f}"


def _share(value):
    return "-" if value is None else _percent(value)


def _held_cell(held: dict) -> str:
    """A "held in physics (test A / test B)" cell: "-" without a validated feasible grasp."""
    if not held["validated"]:
        return "-"
    return f"{_share(held['lift'])} / {_share(held['push'])} (n={held['validated']})"


def held_in_physics(run) -> dict:
    """The physics line of a run from its :class:`~planners.validate.ValidationRun`: the shares of the
    validated feasible grasps held in test A (``lift``) and test B (``push``; None: no such grasp, or
    the test not run), how many were validated, how many the sweep had, and the time it took."""
    group = run.document["by_group"]["feasible"]
    return {"lift": group["held_lift_rate"], "push": group["held_push_rate"], "held": group["held_rate"],
            "validated": group["validated"], "feasible": run.document["sweep_feasible"],
            "validation_s": run.document["timing"]["wall_s_total"]}


def run_facts(summary: dict) -> dict:
    """The per-run line of the tables from a sweep's ``results.json`` dict."""
    return {"converged_rate": summary["converged_rate"], "feasible_rate": summary["feasible_rate"],
            "collision_free_rate": summary["collision_free_rate"], "force_closure_rate": summary["force_closure_rate"],
            "quality_mean_feasible": summary["quality_mean_feasible"],
            "median_steps_converged": summary["steps_converged"].get("median"),
            "us_per_pose_step": summary["timing"]["us_per_pose_step_amortised"],
            "wall_s_plan": summary["timing"]["wall_s_plan_without_compile"],
            "compile_s": summary["timing"]["compile_s"], "poses": summary["poses"], "device": summary["device"]}


def compute_tables(objects=PAPER_OBJECTS, configs: dict | None = None, *, progress: bool = True,
                   validate: ValidationConfig | None = None, validate_limit: int | None = None) -> Tables:
    """Run every sweep the tables need (each distinct one once) and build the tables. Writes nothing.

    ``validate``: the protocol (``[validation]``) to validate each distinct sweep's feasible grasps
    with, right after it is planned (its ``grasps`` is replaced by "feasible"; at most the first
    ``validate_limit`` of them per sweep); adds "held in physics (test A / test B), share of feasible"
    to the markdown and ``table1_held``, ``runs[*].held_in_physics`` and ``validation`` to the payload.
    None (the default): no physics, the tables exactly as without this option."""
    from .validate import sweep_grasps, validate_sweep_grasps

    configs = configs or table_configs()
    objects = tuple(objects)
    labels = tuple(object_name(o) for o in objects)
    cache: dict = {}
    runs: dict[str, Sweep] = {}
    validation = None if validate is None else dataclasses.replace(validate, grasps="feasible")
    if validation is not None:
        validation.validate("validation")  # a bad protocol or limit fails here, before any planning
        if validate_limit is not None and validate_limit < 0:
            raise ValidationError(f"--limit {validate_limit}: must be >= 0")
    checks: dict = {}  # cache key -> ValidationRun
    validations: dict = {}  # run name -> ValidationRun

    def get(hand, obj, method, config: Config, variant: str = "improved") -> Sweep:
        if variant == "paper":
            config = paper_method(config)
        variant = "-" if method == "baseline" else variant
        key = (hand, obj, method, variant, json.dumps(config.to_dict(), sort_keys=True))
        if key not in cache:
            cache[key] = run_sweep(hand, obj, config, method=method, progress=progress)
            name = run_name(hand, obj, method, variant)  # the first run of a name is Table I's / II's
            name = name if name not in runs else f"{name}_{len(runs)}"
            runs[name] = cache[key]
            if validation is not None:
                grasps = sweep_grasps(cache[key], zero_level_resolution=validation.zero_level_resolution)
                checks[key] = validations[name] = validate_sweep_grasps(grasps, validation, limit=validate_limit,
                                                                        progress=progress)
        return cache[key]

    def table(rows_of):
        return {row: {label: get(*args) for label, args in cells.items()} for row, cells in rows_of.items()}

    def planner_rows(hands, config):
        return {f"{hand}|{variant}": {label: (hand, obj, "attractor", config, variant) for obj, label in zip(objects, labels)}
                for hand in hands for variant in VARIANTS}

    table1 = table(planner_rows(("dora", "allegro"), configs["table1"]))
    comparison = {"baseline": {label: ("dora", obj, "baseline", configs["table2"]) for obj, label in zip(objects, labels)}}
    table2 = table({**comparison, **planner_rows(("dora",), configs["table2"])})
    comparison3 = {"baseline": {label: ("dora", obj, "baseline", configs["table3"]) for obj, label in zip(objects, labels)}}
    table3 = table({**comparison3, **planner_rows(("dora",), configs["table3"])})

    def rates(table, key):
        return {row: {label: sweep.summary[key] for label, sweep in cells.items()} for row, cells in table.items()}

    def row_name(row):
        hand, _, variant = row.partition("|")
        if not variant:
            return ROW_NAMES[hand]
        return f"{ROW_NAMES[hand]}, {'paper' + chr(39) + 's method' if variant == 'paper' else 'improved'}"

    def paper_value(table_name, row):
        hand, _, variant = row.partition("|")
        reference = PAPER[table_name].get(hand if table_name == "table1" else ("baseline" if hand == "baseline" else "attractor"))
        return reference if variant in ("", "paper") else None

    md = ["# Reproduction of the paper's Tables I-III", "",
          "Ours beside the paper's (difference in brackets; the paper's numbers stand beside our runs of its method).",
          "Objects are our stand-ins unless paths were given. Levels: see planners/result.py.", ""]
    t1 = rates(table1, "converged_rate")
    md.append(_markdown_table("Table I: planning success rate (converged, the paper's measure)", labels,
                              [(row_name(r), t1[r], paper_value("table1", r)) for r in t1], _percent))
    t1c = rates(table1, "feasible_rate")
    md.append(_markdown_table("Table I (ours): feasible rate (on the surface, collision-free, self-collision-free, "
                              "force closure)", labels, [(row_name(r), t1c[r], None) for r in t1c], _percent))
    if validation is not None:
        sweep_key = {id(sweep): key for key, sweep in cache.items()}
        t1h = {row: {label: held_in_physics(checks[sweep_key[id(sweep)]]) for label, sweep in cells.items()}
               for row, cells in table1.items()}
        limited = "" if validate_limit is None else f", at most {validate_limit} feasible grasps of each run, spread over its poses"
        md.append(_markdown_table(
            "Table I (ours, physics): held in physics (test A / test B), share of feasible", labels,
            [(row_name(r), t1h[r], None) for r in t1h], _held_cell).rstrip("\n")
            + f"\n\nMuJoCo validation ({', '.join(validation.test_names)}{limited}; planners/validate.py): test A "
            f"lifts {100 * validation.lift_height:g} cm and holds {validation.hold_s:g} s, test B pushes with "
            f"{validation.push_force_per_kg:g} N/kg along +-x, +-y, +-z; n = feasible grasps validated; "
            "- = no feasible grasp (or the test not run).\n")
    t2 = rates(table2, "feasible_rate")
    md.append(_markdown_table("Table II: feasible rate, baseline vs proposed (3-finger hand, the same grasp-level test)",
                              labels, [(row_name(r), t2[r], paper_value("table2", r)) for r in t2], _percent))
    t2c = rates(table2, "converged_rate")
    md.append(_markdown_table("Table II (ours): under the old test (every fingertip normal within normal_tol_deg)", labels,
                              [(row_name(r), t2c[r], None) for r in t2c], _percent))
    t3 = rates(table3, "quality_mean_feasible")
    md.append(_markdown_table("Table III: average quality of feasible grasps (Ferrari-Canny, CoF "
                              f"{configs['table3'].quality.friction})", labels,
                              [(row_name(r), t3[r], paper_value("table3", r)) for r in t3], _quality))
    header = "### Per run\n\n| hand | object | method | converged | feasible | mean quality (feasible) | median steps (converged) | us/pose-step | planning s | compile s |\n|---|---|---|---|---|---|---|---|---|---|"
    if validation is not None:
        header = header.replace(" compile s |\n", " compile s | held in physics A / B (share of feasible) |\n") + "---|"
    md.append(header)
    per_run = []
    for key, sweep in cache.items():
        hand, obj, method, variant, _ = key
        facts = run_facts(sweep.summary)
        per_run.append({"hand": hand, "object": obj, "method": method, "variant": variant, **facts})
        line = (f"| {hand} | {object_name(obj)} | {method if method == 'baseline' else f'{method} ({variant})'} | {_percent(facts['converged_rate'])} | {_percent(facts['feasible_rate'])} "
                f"| {facts['quality_mean_feasible']:.4f} | {facts['median_steps_converged']} | {facts['us_per_pose_step']:.1f} "
                f"| {facts['wall_s_plan']:.1f} | {facts['compile_s']:.1f} |")
        if validation is not None:
            per_run[-1]["held_in_physics"] = held_in_physics(checks[key])
            line += f" {_held_cell(per_run[-1]['held_in_physics'])} |"
        md.append(line)
    md.append(f"\nDevice: {per_run[0]['device'] if per_run else '?'}\n")
    payload = {"paper": PAPER, "table1": t1, "table1_feasible": t1c, "table2": t2, "table2_converged": t2c, "table3": t3,
               "runs": per_run,
               "configs": {k: v.to_dict() for k, v in configs.items()}}
    if validation is not None:
        payload["table1_held"] = t1h
        payload["validation"] = {"config": dataclasses.asdict(validation), "limit": validate_limit,
                                 "tests": list(validation.test_names)}
    return Tables(payload=payload, markdown="\n".join(md), runs=runs, labels=labels, configs=configs,
                  validations=validations)


def check_tables_writable(out_dir, force: bool = False) -> Path:
    """Refuse (before any work) if ``out_dir`` already holds tables and ``force`` is off."""
    return files.check_writable(out_dir, TABLE_FILES, force)


def write_tables(tables: Tables, out_dir, force: bool = False) -> list[Path]:
    """Write tables.md/json, Figs. 3 and 8-10 and every run's sweep files under ``runs/`` (and its
    validation files, when validated)."""
    from .figures import fig3, trace_figures
    from .validate import VALIDATION_FILES, write_validation

    validations = tables.validations or {}
    out = check_tables_writable(out_dir, force)
    for name in tables.runs:
        files.check_writable(out / "runs" / name, SWEEP_FILES + (VALIDATION_FILES if name in validations else ()), force)
    paths = []
    for name, sweep in tables.runs.items():
        paths += write_sweep(sweep, out / "runs" / name, force=force)
        if name in validations:
            paths += write_validation(validations[name], out / "runs" / name, force=force)
    figures = {f"fig3_{label}.png": files.figure_bytes(fig3(label, tables.runs[run_name("dora", label, "baseline")],
                                                            tables.runs[run_name("dora", label, "attractor")]))
               for label in tables.labels}
    trace_source = tables.runs[run_name("dora", tables.labels[0], "attractor")]
    for name, figure in zip(("fig8.png", "fig9.png", "fig10.png"), trace_figures(trace_source, tables.configs["table1"].planner)):
        figures[name] = files.figure_bytes(figure)
    return paths + files.write_all(out, {"tables.md": tables.markdown.encode(),
                                         "tables.json": files.json_bytes(tables.payload), **figures})
