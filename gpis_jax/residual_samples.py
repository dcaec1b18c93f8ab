"""Where the GPIS training samples go: greedy residual selection (``[gpis] sampling = "residual"``).

The paper spreads its 60 samples evenly (farthest-point sampling, Sec. III-B2; ``sampling =
"farthest"``, ``configs/paper.toml``). An even spread gives a flat face as many samples as a rim or
a rounded edge, and the GP, smooth at the scale of the sample spacing, rounds and overshoots exactly
there: on the built-in box (4 mm fillets) at 60 even samples the mean normal error at held-out surface
points is 5 deg 1-2 cm from the edges and 17 deg 2-5 mm from them.

``"residual"`` (beyond the paper; ``configs/fine_surface.toml``, not the default: with today's planner
gains the sharper surface gave fewer feasible grasps, README "Results: where the GPIS samples go")
chooses them by greedy residual fitting, the way
Carr et al. (2001, "Reconstruction and representation of 3D objects with radial basis functions")
choose RBF centres: start from the ``residual_start`` share of ``count`` farthest points, fit, measure
the fit's normal error at every candidate (the same dense pool the farthest points come from: area-
weighted random points of the mesh, or the cloud itself), add the worst candidates, no two closer
than half the samples' median spacing, and refit; about ``residual_rounds`` rounds until ``count``
(more where the spacing rule leaves a round short; where no candidate is left, or a round's fit
fails or gives no finite error, the rest continue the farthest-point sampling). Each round's fit is
:func:`gpis_jax.gpis.fit` itself, padded to ``count`` samples. The
sample count, the training-set rules (Eq. 9-12) and the fit are unchanged, so the model is an
ordinary :class:`~gpis_jax.gpis.GPIS` of the same size: only where its samples sit differs.

Cost: one small fit and one pass over the pool per round (about ``4 (count + 15)`` unknowns; the
pool's normals in one jitted program of fixed shapes, compiled once per ``count``). A cloud's pool is
a seeded random subset of at most ``max(50 count, 2000)`` of its points, as a mesh's pool has.
Measured in ``benchmarks/meshes.py`` (README, "Your own scans").

Frames and units: the pool and the result are in the object's frame, metres; scores are angles in
radians between the GP's unit normal and the pool's outward normal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial

from . import gpis as gp
from .errors import PointCloudError
from .safe_math import angle_between
from .samples import SurfaceSamples, farthest_point_subsample, validate_samples


CHUNK = 2048  # pool points per evaluation (one compiled shape; bounds the memory of large clouds)


@jax.jit
def _chunk_errors(model: gp.GPIS, points, normals):
    """Angle (rad) between the GP's unit normal and ``normals`` at ``points`` ((CHUNK, 3) m), (CHUNK,)."""
    return angle_between(jax.vmap(lambda p: gp.surface(model, p)[1])(points), normals)


def normal_errors(model: gp.GPIS, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """:func:`_chunk_errors` over any number of points (the last chunk padded), host numpy (k,)."""
    k = len(points)
    pad = -k % CHUNK
    points = np.concatenate([points, np.repeat(points[:1], pad, axis=0)])
    normals = np.concatenate([normals, np.repeat(normals[:1], pad, axis=0)])
    return np.concatenate([np.asarray(_chunk_errors(model, jnp.asarray(points[i:i + CHUNK]), jnp.asarray(normals[i:i + CHUNK])))
                           for i in range(0, len(points), CHUNK)])[:k]


def _spread_worst(score, points, chosen, take: int, radius: float) -> list[int]:
    """Up to ``take`` indices of the largest ``score``, none within ``radius`` of another new one
    or of ``chosen`` (non-maximum suppression); candidates already chosen score -inf."""
    score = score.copy()
    score[chosen] = -np.inf
    picked: list[int] = []
    taken = points[chosen]
    for j in np.argsort(-score, kind="stable"):
        if len(picked) == take or not np.isfinite(score[j]):
            break
        near = np.concatenate([taken, points[picked]]) if picked else taken
        if np.min(np.sum((near - points[j]) ** 2, axis=1)) > radius ** 2:
            picked.append(int(j))
    return picked


def median_spacing(points) -> float:
    """Median distance (m) from each point of ``points`` (k, 3) to its nearest other point."""
    distances = scipy.spatial.distance.squareform(scipy.spatial.distance.pdist(points))
    np.fill_diagonal(distances, np.inf)
    return float(np.median(distances.min(axis=1)))


def residual_samples(pool_points, pool_normals, count: int, config: gp.GPISConfig, *, seed: int = 0,
                     signed_distance=None, where: str = "surface samples") -> SurfaceSamples:
    """``count`` training samples chosen from the pool by greedy residual fitting (module docstring).

    Args:
      pool_points, pool_normals: ``(P, 3)`` candidate surface points (m) and outward unit normals.
      count: samples wanted (``[gpis] num_samples``); the whole pool if it has no more.
      config: ``[gpis]``: ``residual_start``, ``residual_rounds``, ``sample_normal_weight`` (of the
        farthest-point start) and the fit options (``interior``, ``normal_targets``, kernel, noise).
      seed: the first farthest point.
      signed_distance: the inside test of the fit (``gpis_jax.pipeline.inside_test``), or None.

    Returns:
      :class:`SurfaceSamples`, metres, in selection order (the farthest points first).
    """
    pool_points = np.asarray(pool_points, np.float64)
    pool_normals = np.asarray(pool_normals, np.float64)
    start = max(min(count, config.min_points), int(round(config.residual_start * count)))
    chosen = list(farthest_point_subsample(pool_points, start, seed=seed, normals=pool_normals,
                                           normal_weight=config.sample_normal_weight))
    count = min(count, len(pool_points))
    per_round = -(-(count - len(chosen)) // max(config.residual_rounds, 1))
    with gp.float64_scope():
        while len(chosen) < count:
            try:  # padded to ``count`` samples: every round reuses one compiled Gram and evaluation
                model, _ = gp.fit(pool_points[chosen], pool_normals[chosen], config, where, signed_distance, padded=count)
                errors = normal_errors(model, pool_points, pool_normals)
            except PointCloudError:  # a degenerate round (singular Gram, duplicates): no residual to go by
                errors = np.full(len(pool_points), np.nan)
            radius = 0.5 * median_spacing(pool_points[chosen])
            new = _spread_worst(np.nan_to_num(errors, nan=np.pi), pool_points, chosen,
                                min(per_round, count - len(chosen)), radius)
            if not np.any(np.isfinite(errors)):  # a fit that failed: no residual to go by
                new = []
            if not new:  # no candidate left apart from the samples: continue the farthest points instead
                chosen = list(farthest_point_subsample(pool_points, count, normals=pool_normals,
                                                       normal_weight=config.sample_normal_weight, start=chosen))
                break
            chosen += new
    samples, _ = validate_samples(pool_points[chosen], pool_normals[chosen], min_points=min(10, count), where=where)
    return samples
