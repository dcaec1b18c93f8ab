"""Several starts per grid point, and which of them plan: ``[grid] attempts`` and ``[grid] retry``.

Every grid point has ``attempts`` starts (:func:`planners.grid.attempt_starts`, attempt-major rows
``k * B + i``). Which rows plan (beyond the paper; it plans one start per point):

- ``retry = "all"``: every attempt of every point, in one batch of ``A * B`` rows;
- ``retry = "failed"``: rounds. Round k plans attempt k of the points none of whose attempts
  0..k-1 gave a grasp of the kind ``[grid] keep`` prefers (judged in full,
  :func:`planners.result.summarize`, between rounds): with ``keep = "converged"`` a feasible grasp
  whose plan converged, with ``keep = "quality"`` a feasible one; so a point stops at its first such
  attempt;
- ``retry = "auto"`` (default): ``"failed"`` on a CPU, ``"all"`` on a GPU/TPU.

Both give the same feasible set: the attempts of a point are independent plans, and a point is
feasible when any of its attempts is, so skipping the attempts after a feasible one changes no
point's feasibility (up to float rounding: rows planned in other batches are vectorised
differently, ``planners.batching``), and a point whose attempts include one of the preferred kind
keeps one of that kind either way. What differs is which grasp is kept and the time:
``"all"`` keeps the preferred attempt of the largest epsilon (:func:`planners.result.best_attempts`),
``"failed"`` the first preferred one, so its mean epsilon can be a little lower; ``"failed"`` plans
fewer rows (only the points still without a grasp: measured in the README) but runs ``A`` loops one
after the other. On a CPU the time grows with the rows stepped, so fewer rows pay; a GPU loop
iteration costs about the same for 400 rows as for 4,000 (``planners.planner.compaction_floor``),
so ``A`` loops in a row would cost about ``A`` times one batched loop there, hence ``"auto"``.

Later rounds pad their batches to power-of-two buckets (``pad_to_bucket``), the shapes batch
compaction already compiled, so a round of 173 rows does not compile a loop of its own.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .batching import Rows, plan_rows
from .config import RETRY_MODES, Config
from .grid import PalmGrid, attempt_rows
from .planner import Problem, mesh_platform
from .result import GraspResult, preferred_attempts



def resolve_retry(retry: str, platform: str) -> str:
    """``"all"`` or ``"failed"``: ``retry`` itself, or for ``"auto"`` the mode of ``platform``
    (``"failed"`` on ``"cpu"``, ``"all"`` elsewhere; module docstring)."""
    if retry not in RETRY_MODES:
        raise ValueError(f"retry {retry!r} unknown; modes: {', '.join(RETRY_MODES)}")
    if retry == "auto":
        return "failed" if platform == "cpu" else "all"
    return retry


def attempt_rounds(attempts: int, retry: str) -> list[list[int]]:
    """The attempts each round plans: ``[[0, 1, ..., A-1]]`` for ``"all"``, ``[[0], [1], ...]`` for
    ``"failed"`` (``retry`` resolved, :func:`resolve_retry`)."""
    if retry == "all" or attempts == 1:
        return [list(range(attempts))]
    return [[k] for k in range(attempts)]


class _Table:
    """One object's judged rows, all ``A * B`` of them (rows that did not plan hold zeros)."""

    def __init__(self, rows: int):
        self.rows, self.fields, self.planned = rows, None, np.zeros(rows, bool)

    def store(self, ids: np.ndarray, result: GraspResult) -> None:
        if self.fields is None:
            self.fields = {name: np.zeros((self.rows,) + np.shape(value)[1:], np.asarray(value).dtype)
                           for name, value in result._asdict().items()}
        for name, value in result._asdict().items():
            self.fields[name][ids] = value
        self.planned[ids] = True

    def result(self) -> GraspResult:
        return GraspResult(**self.fields)


def plan_attempts(problems: list[Problem], starts: list[PalmGrid], points: list[int], judge: Callable,
                  config: Config, *, retry: str | None = None, mesh=None, chunk: int | None = None,
                  on_object: Callable | None = None, progress: Callable | None = None,
                  chunk_steps: int = 100) -> tuple[list, dict]:
    """Plan the attempts of every object's grid points (module docstring), judging each round.

    ``starts[k]``: object k's starts (``A * points[k]`` rows, attempt-major); ``judge(k, states)``:
    the :class:`GraspResult` of object k's planned rows (states in the order given);
    ``retry``: ``"all"`` or ``"failed"`` (None: ``[grid] retry`` resolved for the mesh's platform,
    :func:`resolve_retry`). ``on_object(k, result, planned,
    timing)``: called once per object as soon as none of its rows will plan any more, with its
    judged rows (``A * B`` of them), the (A*B,) bool mask of those that planned, and the timing so
    far (the keys of :func:`planners.batching.plan_rows`, plus ``rows``: the rows planned for it).
    ``progress(done, total, steps)``: rows planned so far of the ``total`` known so far.
    Returns ``(per object (result, planned), timing)``; timing as ``plan_rows``, summed over rounds,
    plus ``rows`` (planned, all objects), ``rounds`` and ``retry``.
    """
    attempts = config.grid.attempts
    retry = resolve_retry(config.grid.retry, mesh_platform(mesh)) if retry is None else retry
    tables = [_Table(attempts * count) for count in points]
    pending = [np.ones(count, bool) for count in points]  # no feasible attempt yet
    rows_of = np.zeros(len(problems), int)
    timing = {"compile_s": 0.0, "run_s": 0.0, "iterations": 0, "pose_steps": 0, "compiles": 0, "batches": 0,
              "rows": 0, "rounds": 0, "retry": retry, "devices": 1}
    rounds = attempt_rounds(attempts, retry)
    planned_before = 0
    for number, round_attempts in enumerate(rounds):
        members = [k for k in range(len(problems)) if pending[k].any()]
        if not members:
            break
        ids = {k: np.concatenate([attempt_rows(a, points[k], np.flatnonzero(pending[k])) for a in round_attempts])
               for k in members}
        rows = Rows(object_index=np.repeat(np.arange(len(members)), [len(ids[k]) for k in members]),
                    pose_index=np.concatenate([ids[k] for k in members]),
                    palm_pos=np.concatenate([np.asarray(starts[k].palm_pos)[ids[k]] for k in members]),
                    palm_rot=np.concatenate([np.asarray(starts[k].palm_rot)[ids[k]] for k in members]))
        last = number == len(rounds) - 1
        total = planned_before + len(rows.object_index)

        def finished(j, states, batch_timing, members=members, ids=ids, last=last):
            k = members[j]
            result = judge(k, states)
            tables[k].store(ids[k], result)
            rows_of[k] += len(ids[k])
            kept_first = preferred_attempts(result.feasible, result.converged, config.grid.keep)
            found = np.zeros(points[k], bool)
            np.logical_or.at(found, ids[k] % points[k], kept_first)
            pending[k] &= ~found
            if on_object is not None and (last or not pending[k].any()):
                so_far = {key: timing[key] + batch_timing[key] for key in ("compile_s", "run_s", "iterations")}
                on_object(k, tables[k].result(), tables[k].planned.copy(), dict(so_far, rows=int(rows_of[k])))

        def report(done, steps, base=planned_before, total=total):
            if progress is not None:
                progress(base + done, total, steps)

        _, round_timing = plan_rows([problems[k] for k in members], rows, config.planner, mesh=mesh, chunk=chunk,
                                    on_object=finished, progress=report, chunk_steps=chunk_steps,
                                    pad_to_bucket=number > 0)
        for key in ("compile_s", "run_s", "iterations", "pose_steps", "compiles", "batches"):
            timing[key] += round_timing[key]
        timing["devices"], timing["chunk"] = round_timing["devices"], round_timing["chunk"]
        timing["rounds"] += 1
        planned_before = total
    timing["rows"] = planned_before
    return [(table.result(), table.planned) for table in tables], timing
