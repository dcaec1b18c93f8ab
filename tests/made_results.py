"""Hand-made results for tests of the code that reads them (selection, rates, tables)."""

import numpy as np

from planners.result import LEVELS, GraspResult


def made_result(feasible, converged, quality):
    """A hand-made :class:`GraspResult` of len(feasible) rows (only the flags, quality and palm_pos matter)."""
    count = len(feasible)
    fields = {name: np.zeros(count) for name in GraspResult._fields}
    fields.update({level: np.asarray(feasible) for level in LEVELS})
    fields.update(feasible=np.asarray(feasible), converged=np.asarray(converged), quality=np.asarray(quality, float),
                  palm_pos=np.arange(count, dtype=float)[:, None] * np.ones(3), attempt=np.zeros(count, np.int32),
                  attempt_feasible=np.asarray(feasible)[:, None], attempt_planned=np.ones((count, 1), bool),
                  reason=np.ones(count, int), steps=np.ones(count, int),
                  penetration=np.zeros(count), self_penetration=np.zeros(count))
    return GraspResult(**fields)
