"""Exact signed distance to meshes (gpis_jax.mesh_distance): analytic shapes, built-ins, open meshes."""


import numpy as np
import pytest
import trimesh

from gpis_jax.errors import GraspInputError, MeshError, PointCloudError
from gpis_jax.mesh_distance import MeshDistance, mesh_signed_distance
from gpis_jax.objects import BUILTIN_OBJECTS, load_object

BOX_EXTENTS = np.array([0.06, 0.05, 0.08])  # metres


def _box_sdf(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Analytic signed distance of an axis-aligned box centred at the origin (negative inside)."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside


def _brute_force_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Unsigned distance by testing every triangle (trimesh's exact point-triangle projection)."""
    tri = np.asarray(mesh.triangles)
    out = np.empty(len(points))
    for i, p in enumerate(points):
        closest = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), axis=0))
        out[i] = np.linalg.norm(closest - p, axis=1).min()
    return out


def _surface_points(mesh: trimesh.Trimesh, count: int, seed: int):
    points, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals[face])


def _open_box() -> trimesh.Trimesh:
    """Box with its +z face (two triangles) removed: not watertight."""
    box = trimesh.creation.box(extents=BOX_EXTENTS)
    keep = box.face_normals[:, 2] < 0.5
    mesh = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    assert not mesh.is_watertight and len(mesh.faces) == len(box.faces) - 2
    return mesh


# --------------------------------------------------------------------------------------------------
# Analytic shapes
# --------------------------------------------------------------------------------------------------


def test_icosphere_matches_radial_distance_within_tessellation_error():
    r = 0.04
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=r)
    # the polytope lies between the ball of its face-plane inradius and the ball of radius r
    r_in = float(np.min(np.abs(np.einsum("fi,fi->f", mesh.face_normals, mesh.triangles[:, 0]))))
    sagitta = r - r_in
    assert 0 < sagitta < 1e-4

    rng = np.random.default_rng(0)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = np.concatenate([rng.uniform(0.0, 0.9 * r, 2000), rng.uniform(1.05 * r, 3 * r, 2000)])
    points = directions * radii[:, None]

    d = MeshDistance(mesh)(points)
    analytic = radii - r
    assert np.all(np.abs(d - analytic) <= sagitta + 1e-12)
    assert np.all(d[radii < r_in] < 0) and np.all(d[radii > r] > 0)


def test_box_is_exact_inside_and_outside():
    mesh = trimesh.creation.box(extents=BOX_EXTENTS)
    half = BOX_EXTENTS / 2
    rng = np.random.default_rng(1)
    points = rng.uniform(-2.0, 2.0, size=(5000, 3)) * half  # about 1/8 of them inside
    d = mesh_signed_distance(mesh, points)
    np.testing.assert_allclose(d, _box_sdf(points, half), rtol=0, atol=1e-12)
    inside = np.all(np.abs(points) < half, axis=1)
    assert inside.sum() > 300
    assert np.all(d[inside] < 0) and np.all(d[~inside] > 0)
    # the centre is as deep as the nearest face (y: 25 mm); a far corner point by the 3-D diagonal
    np.testing.assert_allclose(mesh_signed_distance(mesh, [[0.0, 0.0, 0.0]]), [-0.025], atol=1e-15)
    corner = half + np.array([0.003, 0.004, 0.012])
    np.testing.assert_allclose(mesh_signed_distance(mesh, [corner]), [0.013], atol=1e-12)


# --------------------------------------------------------------------------------------------------
# Built-in objects
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def builtin_distances():
    return {name: (load_object(name).mesh, MeshDistance(load_object(name))) for name in BUILTIN_OBJECTS}


def test_teacan_surface_and_5mm_offsets(builtin_distances):
    mesh, distance = builtin_distances["teacan"]
    points, normals = _surface_points(mesh, 2000, seed=2)
    assert np.abs(distance(points)).max() < 1e-6

    delta = 0.005
    outward = distance(points + delta * normals)
    # the teacan mesh is convex: the closest point of an outward offset is where it started
    np.testing.assert_allclose(outward, delta, rtol=0, atol=1e-9)

    inward = distance(points - delta * normals)
    assert np.all(inward < 0)
    assert np.all(inward >= -delta - 1e-12)  # another face may be nearer (rims), never farther
    np.testing.assert_allclose(np.median(inward), -delta, atol=1e-9)
    # exact magnitudes against testing every triangle
    sub = slice(0, None, 40)
    reference = _brute_force_distance(mesh, points[sub] - delta * normals[sub])
    np.testing.assert_allclose(-inward[sub], reference, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", BUILTIN_OBJECTS)
@pytest.mark.parametrize("delta", [0.0005, 0.005])
def test_builtin_offsets_have_the_right_sign_and_at_most_the_offset(builtin_distances, name, delta):
    mesh, distance = builtin_distances[name]
    points, normals = _surface_points(mesh, 1000, seed=3)
    assert np.abs(distance(points)).max() < 1e-6
    outward = distance(points + delta * normals)
    inward = distance(points - delta * normals)
    assert np.all(outward > 0) and np.all(outward <= delta + 1e-12)
    assert np.all(inward < 0) and np.all(inward >= -delta - 1e-12)
    np.testing.assert_allclose(np.median(outward), delta, atol=1e-9)
    np.testing.assert_allclose(np.median(inward), -delta, atol=1e-9)
    if mesh.is_convex:
        np.testing.assert_allclose(outward, delta, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", BUILTIN_OBJECTS)
def test_builtin_random_points_match_brute_force(builtin_distances, name):
    mesh, distance = builtin_distances[name]
    rng = np.random.default_rng(4)
    lo, hi = mesh.bounds
    points = rng.uniform(lo - 0.02, hi + 0.02, size=(60, 3))
    d = distance(points)
    np.testing.assert_allclose(np.abs(d), _brute_force_distance(mesh, points), rtol=0, atol=1e-12)
    # the sign agrees with the exact winding number of the closed mesh (1 inside, 0 outside)
    import igl

    w = igl.winding_number(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), points)
    np.testing.assert_allclose(w, np.round(w), atol=1e-9)
    np.testing.assert_array_equal(d < 0, w > 0.5)


def test_a_sweeps_worth_of_points_is_finite(builtin_distances):
    """A planner sweep's worth of points (160k, float32): all finite (timing lives in benchmarks, not here)."""
    mesh, distance = builtin_distances["mustard_bottle"]
    rng = np.random.default_rng(5)
    lo, hi = mesh.bounds
    points = rng.uniform(lo - 0.01, hi + 0.01, size=(160_000, 3)).astype(np.float32)
    d = distance(points)
    assert d.shape == (160_000,) and np.isfinite(d).all()


# --------------------------------------------------------------------------------------------------
# Meshes that are not watertight; sign rule
# --------------------------------------------------------------------------------------------------


def test_open_box_signs_by_winding_number():
    mesh = _open_box()
    distance = MeshDistance(mesh)
    assert not distance.watertight
    points = np.array(
        [
            [0.0, 0.0, 0.0],  # centre: w ~ 0.9
            [0.01, 0.01, -0.02],  # inside, near the closed bottom
            [0.0, 0.0, 0.035],  # inside, 5 mm below the missing lid: w ~ 0.58
            [0.1, 0.0, 0.0],  # outside beside the box
            [0.0, 0.0, 0.1],  # outside above the hole: w ~ 0.05
            [0.0, 0.0, -0.1],  # outside below
        ]
    )
    d = distance(points)
    np.testing.assert_array_equal(d < 0, [True, True, True, False, False, False])
    # magnitudes are distances to the remaining faces (not scaled by the winding number)
    np.testing.assert_allclose(np.abs(d), _brute_force_distance(mesh, points), rtol=0, atol=1e-12)
    np.testing.assert_allclose(d[0], -0.025, atol=1e-15)
    np.testing.assert_allclose(d[2], -0.025, atol=1e-15)  # the lid is gone: nearest are the y walls


def test_winding_number_matches_exact_on_open_mesh():
    import igl

    mesh = _open_box()
    distance = MeshDistance(mesh)
    rng = np.random.default_rng(6)
    points = rng.uniform(-1.5, 1.5, size=(3000, 3)) * BOX_EXTENTS / 2
    exact = igl.winding_number(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), points)
    w = distance.winding_number(points)
    np.testing.assert_array_equal(w > 0.5, exact > 0.5)
    np.testing.assert_array_equal(distance(points) < 0, exact > 0.5)


@pytest.mark.parametrize("which", ["closed", "open", "teacan"])
def test_depth_is_the_negative_part_of_the_signed_distance(which, builtin_distances):
    """``depth`` skips points outside the bounding box (there the winding number is at most 1/2);
    it must equal ``max(-d, 0)`` of the full query everywhere, points around and inside included."""
    if which == "teacan":
        mesh, distance = builtin_distances["teacan"]
    else:
        mesh = trimesh.creation.box(extents=BOX_EXTENTS) if which == "closed" else _open_box()
        distance = MeshDistance(mesh)
    rng = np.random.default_rng(11)
    low, high = mesh.bounds
    centre, half = (low + high) / 2, (high - low) / 2
    points = centre + rng.uniform(-1.6, 1.6, size=(4000, 3)) * half
    expected = np.maximum(-distance(points), 0.0)
    assert np.sum(expected > 0) > 200 and np.sum(np.any(np.abs(points - centre) > half, axis=1)) > 1000
    np.testing.assert_array_equal(distance.depth(points), expected)
    assert distance.depth(np.zeros((0, 3))).shape == (0,)


def test_inward_wound_watertight_mesh_is_rejected():
    mesh = trimesh.creation.box(extents=BOX_EXTENTS)
    mesh.invert()
    with pytest.raises(MeshError, match="wound inward"):
        MeshDistance(mesh)


def test_hollow_shell_cavity_is_outside():
    outer = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    inner.invert()  # the cavity's wall faces into the cavity
    shell = trimesh.util.concatenate([outer, inner])
    d = MeshDistance(shell)([[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.08, 0.0, 0.0]])
    np.testing.assert_array_equal(np.sign(d), [1.0, -1.0, 1.0])


# --------------------------------------------------------------------------------------------------
# API behaviour
# --------------------------------------------------------------------------------------------------


def test_float32_points_are_accepted():
    mesh = trimesh.creation.box(extents=BOX_EXTENTS)
    points32 = np.random.default_rng(7).uniform(-0.05, 0.05, size=(500, 3)).astype(np.float32)
    d = mesh_signed_distance(mesh, points32)
    assert d.dtype == np.float64 and d.shape == (500,)
    np.testing.assert_array_equal(d, mesh_signed_distance(mesh, points32.astype(np.float64)))
    np.testing.assert_allclose(d, _box_sdf(points32.astype(np.float64), BOX_EXTENTS / 2), atol=1e-12)


def test_reuse_copies_the_mesh_and_accepts_object_sources():
    source = load_object("box")
    distance = MeshDistance(source)
    points = np.random.default_rng(8).uniform(-0.05, 0.05, size=(300, 3))
    first = distance(points)
    np.testing.assert_array_equal(distance(points), first)
    np.testing.assert_array_equal(mesh_signed_distance(source.mesh, points), first)
    mesh = source.mesh
    mesh.apply_translation([1.0, 0.0, 0.0])  # later changes to the mesh do not reach the tree
    np.testing.assert_array_equal(distance(points), first)
    np.testing.assert_array_equal(distance.unsigned(points), np.abs(first))
    assert distance.n_faces == len(mesh.faces) and distance.watertight
    assert "n_faces" in repr(distance)


def test_empty_query_gives_empty_result():
    distance = MeshDistance(trimesh.creation.box())
    assert distance(np.zeros((0, 3))).shape == (0,)
    assert distance.winding_number(np.zeros((0, 3), np.float32)).shape == (0,)


@pytest.mark.parametrize(
    "points, match",
    [
        (np.array([[0.0, 0.0, np.nan], [0.0, 0.0, 0.0]]), r"NaN/inf in rows \[0\]"),
        (np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]), r"NaN/inf in rows \[1\]"),
        (np.zeros((4, 2)), r"shape \(m, 3\); got \(4, 2\)"),
        (np.zeros(3), r"shape \(m, 3\); got \(3,\)"),
        ([["a", "b", "c"]], "numeric"),
    ],
)
def test_bad_points_raise_point_cloud_error(points, match):
    mesh = trimesh.creation.box()
    with pytest.raises(PointCloudError, match=match):
        mesh_signed_distance(mesh, points)
    with pytest.raises(PointCloudError, match=match):
        MeshDistance(mesh).winding_number(points)


def test_bad_meshes_raise_mesh_error(tmp_path):
    with pytest.raises(MeshError, match="no triangles"):
        MeshDistance(trimesh.Trimesh())
    with pytest.raises(MeshError, match="expected a trimesh.Trimesh"):
        MeshDistance(np.zeros((3, 3)))
    nan_mesh = trimesh.creation.box()
    nan_mesh.vertices[0, 0] = np.nan
    with pytest.raises(MeshError, match="NaN/inf"):
        MeshDistance(nan_mesh)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    with pytest.raises(MeshError, match="zero area"):
        MeshDistance(flat)
    cloud = np.random.default_rng(9).normal(size=(50, 3))
    cloud /= np.linalg.norm(cloud, axis=1, keepdims=True)
    np.save(tmp_path / "ball_cloud.npy", np.concatenate([0.05 * cloud, cloud], axis=1))
    with pytest.raises(MeshError, match="'ball_cloud' is a point cloud"):
        mesh_signed_distance(load_object(str(tmp_path / "ball_cloud.npy")), np.zeros((1, 3)))
    assert issubclass(MeshError, GraspInputError)
