"""Random grasps for the quality metric: contacts on random spheres and ellipsoids.

Shared by ``benchmarks/bench_quality.py`` and ``tests/test_quality.py`` (the grasps on which
``planners.quality.epsilon_jax`` is compared with ``epsilon_qhull``). Host numpy only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RandomGrasps(NamedTuple):
    """A batch of B grasps of n contacts: points (B, n, 3) m on the surface, inward_normals (B, n, 3)
    unit, centre (B, 3) m of each body, torque_scale (B,) m (its radius: largest centre-to-surface distance)."""

    points: np.ndarray
    inward_normals: np.ndarray
    centre: np.ndarray
    torque_scale: np.ndarray


def random_grasps(count: int, num_contacts: int, seed: int) -> RandomGrasps:
    """``count`` grasps with ``num_contacts`` contacts each, deterministic in ``seed``.

    Grasp ``i`` lies on an ellipsoid with semi-axes uniform in [3, 12] cm (even ``i``) or a sphere of
    radius uniform in [3, 10] cm (odd ``i``), randomly rotated and centred (0.2 m spread). Contact
    directions are Gaussian, spread over the body, except every third grasp (``i % 3 == 1``), whose
    contacts cluster on one side and so often lack force closure: about half the batch is in closure.
    Normals are the ellipsoid's gradient, normalised and pointing inward.
    """
    rng = np.random.default_rng(seed)
    points, normals, centres, scales = [], [], [], []
    for index in range(count):
        axes = rng.uniform(0.03, 0.12, 3) if index % 2 == 0 else np.full(3, rng.uniform(0.03, 0.1))
        d = rng.normal(size=(num_contacts, 3))
        if index % 3 == 1:
            d += 1.5 * rng.normal(size=3)  # clustered on one side: often no force closure
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        local = d * axes  # on the ellipsoid sum (x_k / a_k)^2 = 1
        gradient = local / axes**2
        rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        centre = rng.normal(scale=0.2, size=3)
        points.append(local @ rotation.T + centre)
        normals.append(-(gradient / np.linalg.norm(gradient, axis=1, keepdims=True)) @ rotation.T)
        centres.append(centre)
        scales.append(axes.max())
    return RandomGrasps(np.asarray(points), np.asarray(normals), np.asarray(centres), np.asarray(scales))
