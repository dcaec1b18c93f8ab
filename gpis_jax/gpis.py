"""The Gaussian process implicit surface: fit (Sec. III-B2), predict (Eq. 5-6), derivatives (Eq. 24-37).

Frames and units. The GP works in *normalised* object coordinates ``x = (p - centre) / scale``
(Eq. 9), with ``centre`` the mean of the surface samples and ``scale = p_max`` the largest pairwise
distance between them (metres). World points ``p`` are in metres. The implicit value ``l`` is
dimensionless (about -1 at the centre, 0 on the surface, +1 on the unit sphere of normalised space);
the normal output ``n`` is the GP's estimate of the gradient ``dl/dx``; its direction is the outward
surface normal, identical in normalised and world frames (the map is a uniform scaling).

Training data (Eq. 10-12): the m surface samples with ``y = [0, n_i]``; one interior sample with
``y = [-1, 0, 0, 0]`` (Eq. 11); 14 exterior samples spread evenly (a Fibonacci lattice)
on the unit sphere with ``y = [1, r_i]`` (Eq. 12). ``psi`` of the thin-plate kernel is the largest
pairwise distance of *all* training inputs, the extra samples included (Appendix A: "the training
inputs X").

Where the interior sample goes (``[gpis] interior``). The paper puts it at the cloud centre
with ``y = -1`` (``"centre"``, Eq. 11). For a non-convex object the centre can lie *outside* the
object (a curved banana: its centre is in the concave bay; a bowl: in its cavity), and the GP then
grows a spurious blob of surface around it. ``"deepest"`` (``configs/paper.toml``) keeps the paper's rule whenever
the centre is inside (judged from the samples: the centre is behind the tangent planes of its 3
nearest samples) and otherwise moves the interior sample to the candidate ``p_i - t n_i`` (t from 2%
to 30% of p_max) that is inside and farthest from every surface sample: a point near the medial axis;
its target stays -1.

``"medial"`` (the default; beyond the paper): the same search, but "inside" and "deep"
come from the mesh's exact signed distance when the object has a mesh (:func:`fit`'s
``signed_distance``, :class:`~gpis_jax.mesh_distance.MeshDistance`; the samples alone misjudge thin
walls: behind the tangent planes of the nearest samples can be the cavity of a bowl), candidates
start at 0.2% of p_max (geometrically spaced, so a 3 mm wall has some), and the target is
``l = -depth / p_max`` (the normalised distance to the surface), not -1: the surface samples ask for
``|dl/dx| = 1``, and a -1 two millimetres inside a wall contradicts them. Measured at 2,000 held-out
samples (``benchmarks/meshes.py``'s shapes, ``sample_normal_weight = 0.1``, 150 points): mean normal
error of the thin bowl 11.9 -> 6.9 deg, of the mug 14.8 -> 11.4 deg; of the banana at 60 points
(same sampling) 3.5 -> 0.7 deg. With ``"deepest"``'s -1 target, the banana's 60-point zero level has
sheets off the object (23 % of its area more than 5 mm off the mesh, up to 46 mm; with ``"medial"``
none; :func:`gpis_jax.fidelity.phantom_surface`), and fingertips planned onto them touch nothing:
hence the default since 2026-12-22 (README, "Results: contacts judged on the mesh"). The
normalisation (Eq. 9) uses the centre in every rule.

Normal targets of thin walls (``[gpis] normal_targets``). With ``"unit"`` (Eq. 10, the paper) the
targets are those of the signed distance, whose slope turns from -1 to +1 across a wall at its
medial surface. A wall thinner than the spacing ``delta`` of the samples on one face
(:func:`sample_spacing`; 4 mm walls, samples 17 mm apart on the 150-sample mug) asks the GP for
that turn between samples it cannot place: on the mug the error at a held-out point grows with the
distance to the nearest sample on its own face, and roughly doubles where a sample on the other
face, a few millimetres away, is nearer (its extrapolated plane points the wrong way there).
``"thickness"`` (beyond the paper) asks for a field the samples can carry: the signed distance with
its ridge rounded to curvature ``1 / delta``. Across a wall of half-thickness ``h < delta`` that is
a parabola, so each sample's normal target is scaled, ``y_i = [0, min(1, h_i / delta) n_i]``
(:func:`normal_scales`; ``h_i`` the largest depth along its inward normal, :func:`half_thickness`),
and the ``"medial"`` interior target is the parabola's minimum, ``-h^2 / (2 delta) / p_max``
(:func:`rounded_depth`; ``-(h - delta / 2) / p_max`` in thicker material, which keeps unit normals).
The zero level and the normal directions asked for are unchanged, and ``l / |dl/dp|`` stays a
first-order distance, but ``l * p_max`` is no longer one near thin walls (smaller by up to ``h /
delta``). Inside is judged by ``signed_distance`` (the mesh's, or a whole cloud's:
:func:`cloud_signed_distance`). Measured at 2,000 held-out samples (``benchmarks/meshes.py``,
``--config thin_walls``, 150 points): mean normal error of the mug 11.4 -> 8.2 deg (distance 0.80
-> 0.52 mm), of the bowl 6.9 -> 3.6 deg; over eight sampling seeds the mug stays within 9.2 deg.

The Gram matrix. With the gradient blocks, the paper's kernel gives a symmetric but indefinite
``K + sigma^2 I`` (Cholesky fails), so the fit uses an LU factorisation (partial pivoting, float64 on
the host, whatever precision the caller computes in later) and reports the condition number. A
consequence: Eq. 6 is not a calibrated posterior variance for this kernel and can come out negative;
:func:`variance` clamps it at zero and flags it. Choose ``kernel = "rbf"`` for a positive-definite
kernel with a proper posterior variance.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import scipy.linalg
import scipy.spatial

from .config import require
from .errors import OptionError, PointCloudError
from .kernels import RBF, ThinPlate, block_kernel, thin_plate_blocks_dx_closed_form
from .precision import cast_floating, einsum, matmul
from .safe_math import fibonacci_sphere, safe_norm, safe_normalize
from .samples import SurfaceSamples, validate_samples

NUM_EXTERIOR_SAMPLES = 14  # Eq. 12
NORMAL_TARGETS = ("unit", "thickness")  # [gpis] normal_targets (module docstring)
# The weights of the indefinite system are large and of both signs, so the predictions cancel
# heavily: every product with them is a full-precision ``precision.matmul`` (GPUs default to TF32).
GRADIENT_FLOOR = 1e-6  # per metre: |dl/dp| below this is floored in the first-order distance


SAMPLINGS = ("farthest", "residual")


@dataclasses.dataclass(frozen=True)
class GPISConfig:
    """Fitting options (section ``[gpis]`` of the config)."""

    num_samples: int = 60  # surface points sampled from a mesh (Sec. III-B2)
    noise_variance: float = 1e-4  # sigma^2 of Eq. 5-6, added to the Gram diagonal
    kernel: str = "thin_plate"  # "thin_plate" (the paper's Eq. 41) or "rbf" (positive definite)
    rbf_length: float = 0.35  # RBF length scale, normalised units (object diameter = 1)
    rbf_amplitude: float = 1.0  # RBF prior variance of l
    duplicate_tol: float = 1e-4  # points closer than this fraction of p_max are merged
    min_points: int = 10  # fewer surface points than this is an error
    interior: str = "medial"  # interior sample (Eq. 11): "centre" (the paper: the centre, l = -1), "deepest" (the centre if inside, else a deep point by the samples; l = -1; configs/paper.toml) or "medial" (as deepest, judged by the mesh or the whole cloud, l = -depth/p_max: no zero-level sheets off the object, thin walls)
    normal_targets: str = "unit"  # normal targets of the surface samples (Eq. 10): "unit" (the paper: the outward unit normal) or "thickness" (beyond the paper, for thin walls: scaled by min(1, h/delta), h the half-thickness of the material behind the sample, delta the samples' spacing; the "medial" interior target rounded to match)
    sample_seed: int = 0  # seed of the surface sampling
    sampling: str = "farthest"  # where the samples go: "farthest" (the paper's even spread, Sec. III-B2) or "residual" (beyond the paper: a farthest-point start, then greedy rounds add the candidates of the largest normal error of the fit; with 100 samples the closest surface, not the most feasible grasps: gpis_jax/residual_samples.py)
    residual_start: float = 0.6  # "residual": share of num_samples placed by farthest-point sampling first
    residual_rounds: int = 8  # "residual": fit-and-add rounds that place the rest
    sample_normal_weight: float = 0.0  # farthest-point sampling distance^2 = |dp|^2 + (w p_max)^2 |dn|^2: w > 0 (e.g. 0.1) samples both sides of thin walls; 0: plain distance (the paper's even spread)
    mesh_components: str = "all"  # mesh cleaning keeps "all" non-debris connected pieces or only the "largest"
    fidelity_points: int = 2000  # held-out surface samples of the fidelity check (the gpis command and every sweep)
    fidelity_normal_deg: float = 15.0  # fidelity guard: warn when the mean normal error at held-out samples exceeds this (deg)
    fidelity_distance_m: float = 0.002  # fidelity guard: warn when the mean distance error at held-out samples exceeds this (m)
    fidelity_phantom_m: float = 0.005  # fidelity guard, mesh objects: zero-level surface farther than this from the real surface is phantom (m)
    fidelity_phantom_share: float = 0.01  # fidelity guard: warn when phantom surface exceeds this share of the zero level's area

    def validate(self, section: str = "gpis") -> None:
        require(self.interior in ("centre", "deepest", "medial"), section,
                f"interior must be 'centre', 'deepest' or 'medial', got {self.interior!r}")
        require(self.kernel in ("thin_plate", "rbf"), section, f"kernel must be 'thin_plate' or 'rbf', got {self.kernel!r}")
        require(self.normal_targets in NORMAL_TARGETS, section,
                f"normal_targets must be 'unit' or 'thickness', got {self.normal_targets!r}")
        require(self.num_samples >= self.min_points, section,
                f"num_samples must be >= min_points = {self.min_points}, got {self.num_samples}")
        require(self.min_points >= 4, section, "min_points must be >= 4")
        require(self.noise_variance >= 0, section, "noise_variance must be >= 0")
        require(self.rbf_length > 0 and self.rbf_amplitude > 0, section, "rbf_length and rbf_amplitude must be > 0")
        require(0 <= self.duplicate_tol < 0.5, section, "duplicate_tol must be in [0, 0.5)")
        require(self.mesh_components in ("all", "largest"), section,
                f"mesh_components must be 'all' or 'largest', got {self.mesh_components!r}")
        require(self.fidelity_points >= 10, section, "fidelity_points must be >= 10")
        require(self.sample_normal_weight >= 0, section, "sample_normal_weight must be >= 0")
        require(self.sampling in SAMPLINGS, section, f"sampling must be 'farthest' or 'residual', got {self.sampling!r}")
        require(0 < self.residual_start <= 1, section, f"residual_start must be in (0, 1], got {self.residual_start}")
        require(int(self.residual_rounds) == self.residual_rounds and self.residual_rounds >= 1, section,
                f"residual_rounds must be an integer >= 1, got {self.residual_rounds}")
        require(self.fidelity_normal_deg > 0 and self.fidelity_distance_m > 0, section,
                "fidelity_normal_deg and fidelity_distance_m must be > 0")
        require(self.fidelity_phantom_m > 0 and 0 <= self.fidelity_phantom_share <= 1, section,
                "fidelity_phantom_m must be > 0 and fidelity_phantom_share in [0, 1]")


class GPIS(NamedTuple):
    """A fitted GPIS: an immutable pytree (jit it, stack several of equal size and vmap them).

    kernel: ``ThinPlate`` or ``RBF`` (a pytree).  train_x: (N, 3) normalised training inputs,
    N = m + 15.  weights: (4N,) ``[K + sigma^2 I]^-1 Y`` (Eq. 5).  lu, pivots: the LU factors of
    ``K + sigma^2 I`` for Eq. 6.  centre: (3,) metres.  scale: () p_max in metres (Eq. 9).
    interior: (3,) metres, the interior training sample (Eq. 11; see the module docstring).
    num_surface: () int, the number of surface samples: ``train_x[:num_surface]`` are the surface
    samples, then the interior sample, then the exterior ones (Eq. 10-12).
    """

    kernel: ThinPlate | RBF
    train_x: jax.Array
    weights: jax.Array
    lu: jax.Array
    pivots: jax.Array
    centre: jax.Array
    scale: jax.Array
    interior: jax.Array
    num_surface: jax.Array

    def astype(self, dtype) -> "GPIS":
        """The same model with float leaves cast to ``dtype`` (e.g. ``jnp.float32`` for speed)."""
        return cast_floating(self, dtype)

    @property
    def surface_x(self):
        """(m, 3) the normalised surface training samples (host numpy)."""
        return np.asarray(self.train_x)[: int(self.num_surface)]


@dataclasses.dataclass(frozen=True)
class FitReport:
    """Host-side facts about a fit (JSON-friendly)."""

    num_surface: int
    num_training: int
    dropped_duplicates: int
    psi: float
    p_max: float
    condition_number: float
    min_eigenvalue: float
    max_eigenvalue: float
    kernel: str
    noise_variance: float
    train_value_rmse: float
    train_normal_rmse: float


def exterior_directions(count: int = NUM_EXTERIOR_SAMPLES) -> np.ndarray:
    """The Eq. 12 exterior sample directions: ``count`` unit vectors spread evenly on the sphere, (count, 3)."""
    return fibonacci_sphere(count)


@contextlib.contextmanager
def float64_scope():
    """Run JAX in float64 inside the block (fit-time linear algebra), whatever the global setting."""
    scope = getattr(jax, "enable_x64", None)
    if scope is None:  # older jax
        from jax.experimental import enable_x64 as scope  # type: ignore
    with scope(True):
        yield


@jax.jit
def _gram(kernel, x):
    """``K(X, X)`` of Eq. 38: (4N, 4N), sample-major blocks ``[l, n]`` per sample."""
    blocks = jax.vmap(lambda a: jax.vmap(lambda b: block_kernel(kernel, a, b))(x))(x)  # (N, N, 4, 4)
    n = x.shape[0]
    return blocks.transpose(0, 2, 1, 3).reshape(4 * n, 4 * n)


def _is_inside(candidates, points, normals, neighbours=3):
    """Host-side inside test from oriented samples: behind the tangent planes of the nearest samples."""
    tree = scipy.spatial.cKDTree(points)
    _, nearest = tree.query(candidates, k=neighbours)
    behind = np.einsum("cki,cki->ck", candidates[:, None, :] - points[nearest], normals[nearest]) < 0
    return behind.all(axis=1)


def cloud_signed_distance(points, normals):
    """A signed distance (m, negative inside) judged from an oriented cloud (m, 3) alone: minus the
    distance to the nearest point where behind the tangent planes of the 3 nearest, else plus it.
    Good where the points are dense next to the walls (a scan's whole cloud); from a few training
    samples it misjudges thin walls (their nearest samples lie centimetres away)."""
    tree = scipy.spatial.cKDTree(points)

    def signed_distance(candidates):
        distance, _ = tree.query(candidates)
        return np.where(_is_inside(candidates, points, normals), -distance, distance)

    return signed_distance


def _inward_candidates(points, normals, depths):
    """Candidate interior points ``p_i - t n_i``, (m k, 3) m: every sample (m, 3) at every depth ``t`` (k,) m."""
    return (points[:, None, :] - depths[None, :, None] * normals[:, None, :]).reshape(-1, 3)


def inward_depths(points, normals, p_max, signed_distance):
    """Along every sample's inward normal: the candidates ``p_i - t n_i`` (m k, 3) m, ``t`` from 0.2% to
    30% of ``p_max`` (k = 30, geometric, so that a 3 mm wall has some), and their depth inside the
    object ``-signed_distance`` (m, k) m (negative outside)."""
    candidates = _inward_candidates(points, normals, np.geomspace(0.002, 0.3, 30) * p_max)
    return candidates, -np.asarray(signed_distance(candidates), dtype=np.float64).reshape(len(points), -1)


def half_thickness(points, normals, p_max, signed_distance):
    """The half-thickness ``h_i`` (m,) m of the material behind each sample: the largest depth along its
    inward normal (the radius of the largest ball inside there, reached at the medial surface; half
    the wall for a wall), 0 where no candidate is inside."""
    return np.maximum(inward_depths(points, normals, p_max, signed_distance)[1].max(axis=1), 0.0)


def sample_spacing(points, normals, neighbours: int = 16):
    """The spacing ``delta`` (m) of the samples on each face: the median distance from a sample to the
    nearest one facing the same way (``n_i . n_j > 0``; so the other face of a thin wall does not
    count) among its ``neighbours`` nearest; 0 if none has such a neighbour."""
    k = min(neighbours, len(points) - 1)
    distance, index = scipy.spatial.cKDTree(points).query(points, k=k + 1)
    same_face = np.einsum("mi,mki->mk", normals, normals[index[:, 1:]]) > 0
    nearest = np.where(same_face, distance[:, 1:], np.inf).min(axis=1)
    return float(np.median(nearest[np.isfinite(nearest)])) if np.isfinite(nearest).any() else 0.0


def rounded_depth(depth, spacing):
    """The target depth (m, >= 0) of ``normal_targets = "thickness"`` at a medial point ``depth`` (m)
    inside: the signed distance with its ridge rounded to curvature ``1 / spacing`` (m), i.e.
    ``depth^2 / (2 spacing)`` up to ``depth = spacing`` (the minimum of the parabola across a wall),
    ``depth - spacing / 2`` beyond (see the module docstring)."""
    depth = np.asarray(depth, dtype=np.float64)
    return np.where(depth <= spacing, depth**2 / (2.0 * spacing), depth - 0.5 * spacing)


def normal_scales(points, normals, p_max, spacing, signed_distance):
    """``normal_targets = "thickness"``: the scale (m,) of each sample's normal target (Eq. 10),
    ``min(1, h_i / spacing)`` (:func:`half_thickness`; ``spacing`` m, :func:`sample_spacing`); all 1
    when ``spacing`` is 0 (no two samples face the same way: nothing to compare a thickness with)."""
    if spacing <= 0:
        return np.ones(len(points))
    return np.minimum(1.0, half_thickness(points, normals, p_max, signed_distance) / spacing)


def interior_point(points, normals, centre, p_max, rule: str = "deepest", signed_distance=None):
    """The interior training sample (Eq. 11) and its target ``l``; see the module docstring.

    Args:
      points, normals: (m, 3) surface samples (m) and outward unit normals.
      centre: (3,) the cloud centre (m); p_max: the normalisation scale (m).
      rule: ``"centre"`` (the paper), ``"deepest"`` or ``"medial"``.
      signed_distance: ``"medial"`` only: ``f(points (k, 3)) -> (k,)`` metres, negative inside (the
        mesh's exact one, or :func:`cloud_signed_distance` of a whole cloud); None: judged from the samples.

    Returns:
      ``(interior (3,) m, target l)``: -1, except ``-depth / p_max`` for ``"medial"``.
    """
    if rule == "centre":
        return centre, -1.0
    if rule == "deepest":
        if _is_inside(centre[None], points, normals)[0]:
            return centre, -1.0
        candidates = _inward_candidates(points, normals, np.linspace(0.02, 0.3, 15) * p_max)
        inside = _is_inside(candidates, points, normals)
        if not inside.any():
            return centre, -1.0
        candidates = candidates[inside]
        clearance, _ = scipy.spatial.cKDTree(points).query(candidates)
        return candidates[np.argmax(clearance)], -1.0
    if signed_distance is None:
        signed_distance = cloud_signed_distance(points, normals)
    centre_depth = -float(np.asarray(signed_distance(centre[None]))[0])
    if centre_depth > 0:
        return centre, -centre_depth / p_max
    candidates, depth = inward_depths(points, normals, p_max, signed_distance)
    depth = depth.reshape(-1)
    if not (depth > 0).any():  # nothing found inside (an open sheet): the centre, a small depth
        return centre, -float(np.min(scipy.spatial.cKDTree(points).query(centre[None])[0])) / p_max
    best = int(np.argmax(depth))
    return candidates[best], -float(depth[best]) / p_max


def training_set(samples: SurfaceSamples, interior_rule: str = "deepest", signed_distance=None,
                 normal_targets: str = "unit"):
    """Normalise (Eq. 9) and add the interior (Eq. 11, :func:`interior_point`) and exterior (Eq. 12) samples.

    ``normal_targets``: ``"unit"`` (Eq. 10: ``y_i = [0, n_i]``) or ``"thickness"``
    (:func:`normal_scales`, the ``"medial"`` target by :func:`rounded_depth`; inside judged by
    ``signed_distance``, None: from the samples).
    Returns ``(x (N,3), y (N,4), centre (3,), p_max, interior (3,))``, float64 numpy.
    """
    points = np.asarray(samples.points, dtype=np.float64)
    normals = np.asarray(samples.normals, dtype=np.float64)
    centre = points.mean(axis=0)
    p_max = float(scipy.spatial.distance.pdist(points).max())
    interior, interior_value = interior_point(points, normals, centre, p_max, interior_rule, signed_distance)
    normal_scale = np.ones(len(points))
    if normal_targets == "thickness":
        inside = cloud_signed_distance(points, normals) if signed_distance is None else signed_distance
        spacing = sample_spacing(points, normals)
        normal_scale = normal_scales(points, normals, p_max, spacing, inside)
        if interior_rule == "medial" and spacing > 0:  # its target is a depth, -depth / p_max: round it too
            interior_value = -float(rounded_depth(-interior_value * p_max, spacing)) / p_max
    x_surface = (points - centre) / p_max
    y_surface = np.concatenate([np.zeros((len(points), 1)), normal_scale[:, None] * normals], axis=1)
    outside = exterior_directions()
    x = np.concatenate([x_surface, ((interior - centre) / p_max)[None], outside])
    y = np.concatenate(
        [y_surface, np.array([[interior_value, 0.0, 0.0, 0.0]]), np.concatenate([np.ones((len(outside), 1)), outside], 1)]
    )
    return x, y, centre, p_max, interior


def make_kernel(config: GPISConfig, x: np.ndarray):
    """The configured kernel for training inputs ``x``; ``psi`` = largest pairwise distance of ``x``."""
    if config.kernel == "rbf":
        return RBF(length=np.float64(config.rbf_length), amplitude=np.float64(config.rbf_amplitude))
    return ThinPlate(psi=np.float64(scipy.spatial.distance.pdist(x).max()))


def gram_matrix(kernel, x: np.ndarray) -> np.ndarray:
    """The ``(4N, 4N)`` Gram matrix ``K`` of training inputs ``x`` (N, 3) in float64 (host numpy; one
    compiled program per N)."""
    with float64_scope():
        return np.asarray(_gram(jax.tree_util.tree_map(jnp.asarray, kernel), jnp.asarray(x, jnp.float64)))


def fit(points, normals, config: GPISConfig = GPISConfig(), where: str = "point cloud", signed_distance=None, *,
        padded: int | None = None):
    """Fit a GPIS to surface samples (metres, outward normals): returns ``(GPIS, FitReport)``.

    Validates the input on the host first (shapes, NaN/inf, zero normals, duplicates, too few
    points: :class:`~gpis_jax.errors.PointCloudError`), then factors ``K + sigma^2 I`` once with LU in
    float64. The returned model holds float64 arrays; call ``.astype(jnp.float32)`` for speed.
    ``signed_distance`` (points (k, 3) m -> (k,) m, negative inside; e.g. a
    :class:`~gpis_jax.mesh_distance.MeshDistance` of the object's mesh) places the interior sample
    (:func:`interior_point`) and, with ``config.normal_targets = "thickness"``, measures the thickness
    behind each sample (:func:`normal_scales`); None judges inside from the samples.

    ``padded`` (>= the number of samples): the model's arrays get the shapes of a ``padded``-sample
    fit, the extra training rows repeating the first one with weight zero, so they change no mean
    prediction and fits of different sample counts share one compiled Gram and one compiled
    evaluation (the residual sampling's rounds, :mod:`gpis_jax.residual_samples`). Such a model
    predicts the mean (Eq. 5) only: it carries no LU factors of Eq. 6 (a (1, 1) placeholder).
    """
    samples, info = validate_samples(
        points, normals, min_points=config.min_points, duplicate_tol=config.duplicate_tol, where=where
    )
    x, y, centre, p_max, interior = training_set(samples, config.interior, signed_distance, config.normal_targets)
    kernel = make_kernel(config, x)
    if padded is not None and padded < len(samples.points):
        raise OptionError(f"{where}: padded = {padded} is fewer than the {len(samples.points)} samples")
    filler = np.repeat(x[:1], 0 if padded is None else padded - len(samples.points), axis=0)
    train_x = np.concatenate([x, filler])
    gram = gram_matrix(kernel, train_x)[: 4 * len(x), : 4 * len(x)]  # the filler rows' part is never used
    system = gram + config.noise_variance * np.eye(len(gram))
    eigenvalues = np.linalg.eigvalsh(0.5 * (system + system.T))
    condition = float(np.abs(eigenvalues).max() / max(np.abs(eigenvalues).min(), 1e-300))
    if not np.isfinite(condition) or condition > 1e14:
        raise PointCloudError(
            f"{where}: the GPIS Gram matrix is singular (condition number {condition:.3g}); "
            "the points are degenerate (nearly coplanar duplicates?) or noise_variance is too small"
        )
    lu, pivots = scipy.linalg.lu_factor(system, check_finite=True)
    targets = y.reshape(-1)
    weights = scipy.linalg.lu_solve((lu, pivots), targets)
    fitted = gram @ weights
    residual = (fitted - targets).reshape(-1, 4)[: len(samples.points)]
    if len(filler):
        weights = np.concatenate([weights, np.zeros(4 * len(filler))])
    if padded is not None:
        lu, pivots = np.zeros((1, 1)), np.zeros(1, np.int32)
    model = GPIS(
        kernel=kernel,
        train_x=train_x,
        weights=weights,
        lu=lu,
        pivots=pivots.astype(np.int32),
        centre=centre,
        scale=np.float64(p_max),
        interior=interior,
        num_surface=np.int32(len(samples.points)),
    )
    model = jax.tree_util.tree_map(jnp.asarray, model) if jax.config.x64_enabled else model.astype(jnp.float32)
    report = FitReport(
        num_surface=len(samples.points),
        num_training=len(x),
        dropped_duplicates=int(info.get("n_duplicates", 0)),
        psi=float(getattr(kernel, "psi", np.nan)),
        p_max=p_max,
        condition_number=condition,
        min_eigenvalue=float(eigenvalues.min()),
        max_eigenvalue=float(eigenvalues.max()),
        kernel=config.kernel,
        noise_variance=config.noise_variance,
        train_value_rmse=float(np.sqrt(np.mean(residual[:, 0] ** 2))),
        train_normal_rmse=float(np.sqrt(np.mean(np.sum(residual[:, 1:] ** 2, axis=1)))),
    )
    return model, report


# ----------------------------------------------------------------------------------------------
# Prediction at ONE point (vmap over points at the call site).


def to_normalized(gpis: GPIS, point):
    """World point (3,) in metres -> normalised GP input (Eq. 9)."""
    return (point - gpis.centre) / gpis.scale


def cross_covariance(gpis: GPIS, x):
    """``K_*`` of Eq. 39 at a normalised point ``x`` (3,): shape (4, 4N)."""
    blocks = jax.vmap(lambda b: block_kernel(gpis.kernel, x, b))(gpis.train_x)  # (N, 4, 4)
    return blocks.transpose(1, 0, 2).reshape(4, -1)


def mean_normalized(gpis: GPIS, x):
    """Posterior mean ``E(y) = K_* [K + sigma^2 I]^-1 Y`` (Eq. 5) at normalised ``x``: ``[l, n]`` (4,)."""
    return matmul(cross_covariance(gpis, x), gpis.weights)


def mean(gpis: GPIS, point):
    """Eq. 5 at a world point (3,) in metres: ``[l, n]`` (4,), ``n`` unnormalised (= dl/dx)."""
    return mean_normalized(gpis, to_normalized(gpis, point))


def surface(gpis: GPIS, point):
    """``(l, unit outward normal (3,))`` at a world point in metres."""
    y = mean(gpis, point)
    return y[0], safe_normalize(y[1:])


def first_order_distance(l, dl_dp):
    """First-order signed distance (m) to the zero level from a value ``l`` and its world gradient
    ``dl_dp`` (3,) per metre: ``l / |dl/dp|`` (negative inside). The one home of this formula."""
    return l / jnp.maximum(safe_norm(dl_dp), GRADIENT_FLOOR)


def signed_distance(gpis: GPIS, point):
    """First-order signed distance (m) of a world point to the GPIS zero level, ``l / |dl/dp|``.

    ``dl/dp`` is taken as the GP's own gradient output ``n / p_max`` (Eq. 5, 37): one posterior
    mean evaluation instead of a Jacobian, cheap enough for every link point of every pose.
    """
    y = mean(gpis, point)
    return first_order_distance(y[0], y[1:] / gpis.scale)


def value(gpis: GPIS, point):
    """Only ``l`` at a world point (cheaper than :func:`mean`: the first row of ``K_*``)."""
    x = to_normalized(gpis, point)
    row = jax.vmap(
        lambda b: jnp.concatenate(
            [gpis.kernel.value(x, b)[None], jax.grad(gpis.kernel.value, argnums=1)(x, b)]
        )
    )(gpis.train_x)
    return matmul(row.reshape(-1), gpis.weights)


def covariance_normalized(gpis: GPIS, x):
    """Eq. 6 at normalised ``x``: the 4x4 ``k(x, x) - K_* [K + sigma^2 I]^-1 K_*^T`` (not clamped)."""
    k_star = cross_covariance(gpis, x)
    solved = jsl.lu_solve((gpis.lu, gpis.pivots), k_star.T)
    return block_kernel(gpis.kernel, x, x) - matmul(k_star, solved)


def variance(gpis: GPIS, point):
    """Variance of ``l`` at a world point (Eq. 6), clamped at 0: returns ``(variance, was_negative)``.

    With the thin-plate kernel the Gram matrix is indefinite, so this is a geometric spread measure
    rather than a calibrated posterior variance (see the module docstring); it can come out
    negative, which is flagged. Use the RBF kernel for a calibrated variance.
    """
    raw = covariance_normalized(gpis, to_normalized(gpis, point))[0, 0]
    return jnp.maximum(raw, 0.0), raw < 0


def mean_jacobian_normalized(gpis: GPIS, x):
    """``dE/dx`` (4, 3) at normalised ``x`` by ``jax.jacfwd`` of Eq. 5 (Eq. 24-25)."""
    return jax.jacfwd(mean_normalized, argnums=1)(gpis, x)


def mean_jacobian_closed_form(gpis: GPIS, x, approach_direction=None):
    """``dE/dx`` (4, 3) at normalised ``x`` from the closed forms Eq. 25-33 (thin-plate kernel only).

    ``approach_direction`` (3,) fixes ``D`` at a training point (Eq. 33); see
    :func:`~gpis_jax.kernels.thin_plate_blocks_dx_closed_form`.
    """
    if not isinstance(gpis.kernel, ThinPlate):
        raise OptionError(f"mean_jacobian_closed_form: closed-form derivatives exist for the paper's thin-plate "
                          f"kernel only; this GPIS has {type(gpis.kernel).__name__} (use mean_jacobian_normalized)")
    d_blocks = jax.vmap(
        lambda b: thin_plate_blocks_dx_closed_form(gpis.kernel.psi, x, b, approach_direction)
    )(gpis.train_x)  # (N, 4, 4, 3)
    d_k_star = d_blocks.transpose(1, 0, 2, 3).reshape(4, -1, 3)  # Eq. 26, (4, 4N, 3)
    return einsum("ajk,j->ak", d_k_star, gpis.weights)  # Eq. 25


class SurfaceDerivatives(NamedTuple):
    """GPIS quantities at a world point, with derivatives in world units (Eq. 35, 37).

    l: ().  normal: (3,) unit outward.  dl_dp: (3,) per metre (Eq. 37).
    dn_dp: (3, 3) derivative of the *unit* normal per metre (Eq. 35, with the normalisation's
    Jacobian applied so that it maps into the tangent plane).
    """

    l: jax.Array
    normal: jax.Array
    dl_dp: jax.Array
    dn_dp: jax.Array


def surface_derivatives(gpis: GPIS, point) -> SurfaceDerivatives:
    """:class:`SurfaceDerivatives` at a world point (3,) in metres (derivatives by ``jax.jacfwd``)."""
    x = to_normalized(gpis, point)
    def mean_twice(x):
        y = mean_normalized(gpis, x)
        return y, y

    dy_dx, y = jax.jacfwd(mean_twice, has_aux=True)(x)
    gradient = y[1:]
    normal = safe_normalize(gradient)
    length = jnp.maximum(jnp.linalg.norm(gradient), 1e-12)
    projector = (jnp.eye(3, dtype=gradient.dtype) - jnp.outer(normal, normal)) / length
    dn_dx = projector @ dy_dx[1:]
    return SurfaceDerivatives(
        l=y[0], normal=normal, dl_dp=dy_dx[0] / gpis.scale, dn_dp=dn_dx / gpis.scale
    )
