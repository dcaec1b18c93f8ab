"""Objects and surface samples (paper Sec. III-B2): built-ins, loading, sampling, validation."""

import warnings

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from gpis_jax.errors import ConfigError, MeshError, PointCloudError
from gpis_jax.objects import (
    BUILTIN_OBJECTS,
    ObjectSource,
    dense_samples,
    load_object,
    make_object,
    sample_surface,
)
from gpis_jax.samples import (
    SurfaceSamples,
    estimate_normals,
    farthest_point_subsample,
    validate_samples,
)

STATED_EXTENTS = {  # metres, from the task's description of each stand-in
    "teacan": (0.07, 0.07, 0.10),
    "mustard_bottle": (0.097, 0.067, 0.191),
    "banana": (0.178, 0.109, 0.037),
    "sphere": (0.08, 0.08, 0.08),
    "box": (0.06, 0.05, 0.08),
}


def _angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _fibonacci_sphere(n, radius):
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azim = np.pi * (1 + 5**0.5) * i
    unit = np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], 1)
    return radius * unit, unit


def _write_ply_cloud(path, points, normals=None):
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    rows = points if normals is None else np.hstack([points, normals])
    with open(path, "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n")
        f.writelines(f"property double {p}\n" for p in props)
        f.write("end_header\n")
        f.writelines(" ".join(repr(float(v)) for v in row) + "\n" for row in rows)


def _winding_number(mesh, queries):
    """Generalised winding number of a closed mesh at ``queries`` (Van Oosterom-Strackee solid
    angles): 1 inside, 0 outside. Plain NumPy, so the tests need no ray-casting backend (rtree)."""
    out = []
    for q in np.atleast_2d(queries):
        a, b, c = (mesh.triangles - q).transpose(1, 0, 2)
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ij,ij->i", a, b) * lc
            + np.einsum("ij,ij->i", b, c) * la
            + np.einsum("ij,ij->i", c, a) * lb
        )
        out.append(np.sum(2 * np.arctan2(det, den)) / (4 * np.pi))
    return np.array(out)


def _assert_outward(mesh, samples, eps=5e-4):
    """Stepping eps (m) along the normal leaves the solid; stepping against it enters it."""
    np.testing.assert_allclose(_winding_number(mesh, samples.points + eps * samples.normals), 0.0, atol=0.01)
    np.testing.assert_allclose(_winding_number(mesh, samples.points - eps * samples.normals), 1.0, atol=0.01)


# ------------------------------------------------------------------------------ built-ins


@pytest.mark.parametrize("name", BUILTIN_OBJECTS)
def test_builtin_extents_watertight_centred(name):
    mesh = make_object(name)
    np.testing.assert_allclose(mesh.extents, STATED_EXTENTS[name], rtol=0.05)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward winding
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-9)
    assert mesh.euler_number == 2  # one closed surface of genus 0


def test_builtin_volumes_are_plausible():
    # the teacan is a cylinder with 3 mm rounded rims: slightly less than pi r^2 h
    cylinder = np.pi * 0.035**2 * 0.10
    assert 0.97 * cylinder < make_object("teacan").volume < cylinder
    assert make_object("sphere").volume == pytest.approx(4 / 3 * np.pi * 0.04**3, rel=0.01)
    assert 0.97 * 0.06 * 0.05 * 0.08 < make_object("box").volume < 0.06 * 0.05 * 0.08


def test_make_object_unknown_name_lists_builtins():
    with pytest.raises(MeshError, match="unknown built-in object 'mug'.*teacan, mustard_bottle, banana"):
        make_object("mug")


def test_make_object_returns_independent_copies():
    a = make_object("box")
    a.apply_translation([1.0, 0, 0])
    np.testing.assert_allclose(make_object("box").bounds.mean(axis=0), 0.0, atol=1e-9)


# ------------------------------------------------------------------------------ sampling


@pytest.mark.parametrize("name", BUILTIN_OBJECTS)
def test_sample_surface_count_reproducible_even_outward(name):
    source = load_object(name)
    s = sample_surface(source, count=60, seed=0)
    assert isinstance(s, SurfaceSamples)
    assert s.points.shape == (60, 3) and s.normals.shape == (60, 3)
    assert s.points.dtype == np.float64
    again = sample_surface(source, count=60, seed=0)
    np.testing.assert_array_equal(s.points, again.points)
    np.testing.assert_array_equal(s.normals, again.normals)
    assert not np.allclose(sample_surface(source, count=60, seed=1).points, s.points)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-12)
    # evenly spread: the closest pair is not much closer than the typical neighbour spacing
    nn = cKDTree(s.points).query(s.points, k=2)[0][:, 1]
    assert nn.min() > 0.6 * nn.mean()
    # outward
    centre = source.mesh.bounds.mean(axis=0)
    assert np.mean(np.einsum("ij,ij->i", s.normals, s.points - centre)) > 0
    _assert_outward(source.mesh, s)


def test_sample_surface_more_even_than_random():
    source = load_object("mustard_bottle")
    fps = sample_surface(source, count=60, seed=0).points
    rnd = dense_samples(source, count=60, seed=0).points
    gap_fps = cKDTree(fps).query(fps, k=2)[0][:, 1].min()
    gap_rnd = cKDTree(rnd).query(rnd, k=2)[0][:, 1].min()
    assert gap_fps > 3 * gap_rnd


def test_sphere_normals_are_radial():
    source = load_object("sphere")
    for s in (sample_surface(source, 60, seed=3), dense_samples(source, 500)):
        radial = s.points / np.linalg.norm(s.points, axis=1, keepdims=True)
        np.testing.assert_allclose(s.normals, radial, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(s.points, axis=1), 0.04, atol=5e-5)


def test_box_flat_face_normals_are_axis_aligned():
    s = dense_samples(load_object("box"), 1000, seed=4)
    half, r = np.array([0.03, 0.025, 0.04]), 0.004
    on_face = np.abs(s.points) >= half - 1e-9  # which coordinate is at a flat face
    flat = on_face.sum(axis=1) == 1
    assert flat.sum() > 700  # most of the area is flat
    expected = np.sign(s.points) * on_face
    np.testing.assert_allclose(s.normals[flat], expected[flat], atol=1e-9)
    # on the rounded edges the normal points from the inner box to the point
    inner = half - r
    offset = s.points - np.clip(s.points, -inner, inner)
    np.testing.assert_allclose(s.normals, offset / np.linalg.norm(offset, axis=1, keepdims=True), atol=2e-3)


def test_dense_samples_differ_from_training_and_reproduce():
    source = load_object("teacan")
    train = sample_surface(source)
    dense = dense_samples(source)
    assert dense.points.shape == (2000, 3)
    np.testing.assert_array_equal(dense.points, dense_samples(source).points)
    assert cKDTree(dense.points).query(train.points)[0].min() > 1e-9
    centre = np.zeros(3)
    assert np.mean(np.einsum("ij,ij->i", dense.normals, dense.points - centre)) > 0


def test_sample_count_must_be_positive():
    with pytest.raises(ConfigError, match="count must be an integer >= 1"):
        sample_surface(load_object("sphere"), count=0)


# ------------------------------------------------------------------------------ normal estimation


def test_estimate_normals_sphere_cloud_matches_radial():
    points, radial = _fibonacci_sphere(800, 0.04)
    normals = estimate_normals(points)
    assert _angles_deg(normals, radial).max() < 5.0


def test_estimate_normals_box_cloud():
    dense = dense_samples(load_object("box"), 2000, seed=5)
    normals = estimate_normals(dense.points)
    dots = np.einsum("ij,ij->i", normals, dense.normals)
    assert (dots > 0).all()  # every normal outward, edges included
    # away from the rounded edges (6 mm margin inside each flat face) the faces are exact
    half, margin = np.array([0.03, 0.025, 0.04]), 0.006 + 0.004
    face_axis = np.argmax(np.abs(dense.points) / half, axis=1)
    tangential = np.abs(dense.points) < half - margin
    tangential[np.arange(len(face_axis)), face_axis] = True
    interior = tangential.all(axis=1)
    assert interior.sum() > 500
    assert _angles_deg(normals[interior], dense.normals[interior]).max() < 5.0


def test_estimate_normals_orients_a_non_star_shaped_banana():
    dense = dense_samples(load_object("banana"), 2000, seed=6)
    centre = dense.points.mean(axis=0)
    # the plain "away from the centroid" rule would get these points wrong...
    assert (np.einsum("ij,ij->i", dense.normals, dense.points - centre) < 0).sum() > 50
    # ...the spanning-tree propagation gets all of them right
    normals = estimate_normals(dense.points)
    assert (np.einsum("ij,ij->i", normals, dense.normals) > 0).all()
    assert np.median(_angles_deg(normals, dense.normals)) < 5.0


def test_estimate_normals_rejects_bad_points():
    with pytest.raises(PointCloudError, match=r"NaN/inf in rows \[2\]"):
        estimate_normals(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [0, 1, 0], [0, 0, 1.0]]))
    with pytest.raises(PointCloudError, match="need at least 4"):
        estimate_normals(np.eye(3))


# ------------------------------------------------------------------------------ farthest points


def test_farthest_point_subsample_properties():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3))
    idx = farthest_point_subsample(pts, 40, seed=7)
    assert idx.shape == (40,) and len(np.unique(idx)) == 40
    np.testing.assert_array_equal(idx, farthest_point_subsample(pts, 40, seed=7))
    # greedy rule: each chosen point is the farthest from those chosen before it
    for t in (1, 10, 39):
        d = np.min(np.linalg.norm(pts[:, None] - pts[idx[:t]][None], axis=-1), axis=1)
        assert d[idx[t]] == pytest.approx(d.max())
    # more wanted than there are: all of them, no repeats, even with duplicate points
    dup = np.vstack([pts[:5], pts[:5]])
    all_idx = farthest_point_subsample(dup, 50, seed=0)
    assert sorted(all_idx) == list(range(10))


# ------------------------------------------------------------------------------ validation


def _cloud(m=20, seed=0):
    points, normals = _fibonacci_sphere(m, 0.05)
    return points, normals


def test_validate_samples_accepts_and_normalises():
    points, normals = _cloud()
    samples, info = validate_samples(points, 3.0 * normals)
    np.testing.assert_allclose(samples.normals, normals, atol=1e-12)
    assert info["n_normalised"] == 20 and info["n_duplicates"] == 0
    diameter = np.max(np.linalg.norm(points[:, None] - points[None], axis=-1))
    assert info["diameter_m"] == pytest.approx(diameter)


def test_validate_samples_drops_duplicates_keeping_first():
    points, normals = _cloud()
    points2 = np.vstack([points, points[3] + 1e-7, points[7]])
    normals2 = np.vstack([normals, -normals[3], normals[7]])
    samples, info = validate_samples(points2, normals2)
    assert info["n_duplicates"] == 2 and len(samples.points) == 20
    np.testing.assert_array_equal(info["kept_indices"], np.arange(20))
    np.testing.assert_allclose(samples.normals[3], normals[3])  # the first one's normal is kept


@pytest.mark.parametrize(
    "points, normals, match",
    [
        (np.zeros((20, 2)), np.zeros((20, 3)), r"points must have shape \(m, 3\); got \(20, 2\)"),
        (_cloud()[0], _cloud()[1][:19], "same number of rows"),
        (_cloud()[0][:5], _cloud()[1][:5], "5 points given; need at least 10"),
        (np.ones((20, 3)), _cloud()[1], "only 1 distinct points remain after dropping 19 duplicates"),
    ],
)
def test_validate_samples_errors(points, normals, match):
    with pytest.raises(PointCloudError, match=match):
        validate_samples(points, normals, where="test cloud")


def test_validate_samples_names_bad_rows_and_place():
    points, normals = _cloud()
    bad = points.copy()
    bad[3, 1] = np.nan
    bad[11, 0] = np.inf
    with pytest.raises(PointCloudError, match=r"^my\.npy: points contain NaN/inf in rows \[3, 11\]"):
        validate_samples(bad, normals, where="my.npy")
    zero = normals.copy()
    zero[5] = 0.0
    with pytest.raises(PointCloudError, match=r"normals have zero length in rows \[5\]"):
        validate_samples(points, zero)
    nan_n = normals.copy()
    nan_n[0, 2] = np.nan
    with pytest.raises(PointCloudError, match=r"normals contain NaN/inf in rows \[0\]"):
        validate_samples(points, nan_n)


# ------------------------------------------------------------------------------ loading meshes


def test_load_builtin():
    source = load_object("banana")
    assert isinstance(source, ObjectSource) and source.source == "builtin" and not source.is_cloud
    np.testing.assert_allclose(source.extents, STATED_EXTENTS["banana"], rtol=1e-9)
    scaled = load_object("banana", scale=2.0)
    np.testing.assert_allclose(scaled.extents, 2 * np.array(STATED_EXTENTS["banana"]), rtol=1e-9)
    s = sample_surface(scaled)
    _assert_outward(scaled.mesh, s, eps=1e-3)


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb", "off"])
def test_mesh_file_round_trip(tmp_path, ext):
    original = make_object("mustard_bottle")
    path = tmp_path / f"mustard.{ext}"
    original.export(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        source = load_object(str(path))
    assert not [w for w in caught if "millimetres" in str(w.message) or "watertight" in str(w.message)]
    assert source.name == "mustard" and source.source == str(path)
    assert source.mesh.is_watertight and source.mesh.volume > 0
    assert len(source.mesh.faces) == len(original.faces)
    np.testing.assert_allclose(source.mesh.bounds, original.bounds, atol=1e-6)
    s = sample_surface(source)
    assert s.points.shape == (60, 3)
    _assert_outward(source.mesh, s)


def test_inverted_mesh_file_is_made_outward(tmp_path):
    mesh = make_object("teacan")
    mesh.invert()
    assert mesh.volume < 0
    mesh.export(tmp_path / "inside_out.stl")
    source = load_object(str(tmp_path / "inside_out.stl"))
    assert source.mesh.volume > 0
    _assert_outward(source.mesh, sample_surface(source))


def test_sharp_box_file_keeps_exact_face_normals(tmp_path):
    # an 8-vertex box: every vertex is a corner, so averaging across edges would tilt the normals
    trimesh.creation.box(extents=(0.05, 0.04, 0.03)).export(tmp_path / "sharp.stl")
    source = load_object(str(tmp_path / "sharp.stl"))
    assert len(source.mesh.vertices) == 8 and source.vertex_normals is None
    s = dense_samples(source, 300)
    half = np.array([0.025, 0.02, 0.015])
    on_face = np.isclose(np.abs(s.points), half, atol=1e-12)
    assert (on_face.sum(axis=1) >= 1).all()
    expected = np.sign(s.points) * on_face
    np.testing.assert_allclose(s.normals, expected, atol=1e-12)


def test_glb_scene_with_two_parts_is_concatenated(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(make_object("sphere"), node_name="ball")
    shift = trimesh.transformations.translation_matrix([0.2, 0, 0])
    scene.add_geometry(make_object("box"), node_name="block", transform=shift)
    scene.export(tmp_path / "two.glb")
    source = load_object(str(tmp_path / "two.glb"))
    assert len(source.mesh.faces) == len(make_object("sphere").faces) + len(make_object("box").faces)
    np.testing.assert_allclose(source.mesh.bounds, [[-0.04, -0.04, -0.04], [0.23, 0.04, 0.04]], atol=1e-6)
    _assert_outward(source.mesh, sample_surface(source))


def test_millimetre_file_warns_and_scale_fixes_it(tmp_path):
    mesh = make_object("teacan")
    mesh.apply_scale(1000.0)
    mesh.export(tmp_path / "can_mm.stl")
    with pytest.warns(UserWarning, match="extents look like millimetres; pass --scale 0.001"):
        source = load_object(str(tmp_path / "can_mm.stl"))
    np.testing.assert_allclose(source.extents, [70, 70, 100], rtol=1e-6)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*millimetres.*")
        fixed = load_object(str(tmp_path / "can_mm.stl"), scale=0.001)
    np.testing.assert_allclose(fixed.extents, STATED_EXTENTS["teacan"], rtol=1e-6)


def test_open_mesh_warns_and_is_usable(tmp_path):
    mesh = make_object("teacan")
    mesh.update_faces(np.arange(len(mesh.faces)) >= 64)  # drop the bottom pole's fan: a hole
    mesh.export(tmp_path / "open.obj")
    with pytest.warns(UserWarning, match=r"not watertight \(64 open edges\)"):
        source = load_object(str(tmp_path / "open.obj"))
    s = sample_surface(source)
    assert s.points.shape == (60, 3)
    assert np.mean(np.einsum("ij,ij->i", s.normals, s.points)) > 0


def test_bad_scale():
    with pytest.raises(ConfigError, match="scale must be a positive"):
        load_object("sphere", scale=-1.0)


# ------------------------------------------------------------------------------ loading clouds


@pytest.fixture(scope="module")
def sphere_cloud():
    return _fibonacci_sphere(400, 0.04)


def _check_cloud_source(source, points, normals):
    assert source.is_cloud and source.mesh is None
    np.testing.assert_allclose(source.points, points, atol=1e-8)  # float32 files round
    assert _angles_deg(source.normals, normals).max() < 5.0
    s = sample_surface(source)
    assert s.points.shape == (60, 3)
    # the training samples are a subset of the cloud, with their normals
    dist, idx = cKDTree(source.points).query(s.points)
    assert dist.max() == 0.0
    np.testing.assert_allclose(s.normals, source.normals[idx], atol=1e-12)


@pytest.mark.parametrize("with_normals", [True, False])
def test_ply_cloud(tmp_path, sphere_cloud, with_normals):
    points, normals = sphere_cloud
    path = tmp_path / "cloud.ply"
    _write_ply_cloud(path, points, 2.0 * normals if with_normals else None)
    source = load_object(str(path))
    assert source.normals_estimated is (not with_normals)
    _check_cloud_source(source, points, normals)
    if with_normals:  # read from the file, not estimated
        np.testing.assert_allclose(source.normals, normals, atol=1e-12)


def test_ply_cloud_written_by_trimesh(tmp_path, sphere_cloud):
    points, normals = sphere_cloud
    trimesh.PointCloud(points).export(tmp_path / "pc.ply")
    source = load_object(str(tmp_path / "pc.ply"))
    assert source.normals_estimated
    _check_cloud_source(source, points, normals)


@pytest.mark.parametrize("with_normals", [True, False])
def test_npy_cloud(tmp_path, sphere_cloud, with_normals):
    points, normals = sphere_cloud
    array = np.hstack([points, normals]) if with_normals else points
    np.save(tmp_path / "cloud.npy", array)
    source = load_object(str(tmp_path / "cloud.npy"))
    assert source.normals_estimated is (not with_normals)
    _check_cloud_source(source, points, normals)


@pytest.mark.parametrize("with_normals", [True, False])
def test_npz_cloud(tmp_path, sphere_cloud, with_normals):
    points, normals = sphere_cloud
    arrays = {"points": points, "normals": normals} if with_normals else {"points": points}
    np.savez(tmp_path / "cloud.npz", **arrays)
    source = load_object(str(tmp_path / "cloud.npz"))
    _check_cloud_source(source, points, normals)
    dense = dense_samples(source, count=100)
    assert dense.points.shape == (100, 3)


def test_cloud_in_millimetres_warns_and_scales(tmp_path, sphere_cloud):
    points, normals = sphere_cloud
    np.save(tmp_path / "mm.npy", np.hstack([1000 * points, normals]))
    with pytest.warns(UserWarning, match="extents look like millimetres"):
        load_object(str(tmp_path / "mm.npy"))
    source = load_object(str(tmp_path / "mm.npy"), scale=0.001)
    np.testing.assert_allclose(source.points, points, atol=1e-12)


# ------------------------------------------------------------------------------ bad files


def test_missing_files():
    with pytest.raises(MeshError, match="'nope.obj' does not exist"):
        load_object("nope.obj")
    with pytest.raises(MeshError, match=r"'mug' does not exist and not a built-in \(teacan"):
        load_object("mug")
    with pytest.raises(PointCloudError, match="does not exist"):
        load_object("nope.npz")


def test_unsupported_extension(tmp_path):
    (tmp_path / "cloud.xyz").write_text("0 0 0\n")
    with pytest.raises(MeshError, match=r"unsupported file type '\.xyz'; supported: .*\.obj.*\.stl"):
        load_object(str(tmp_path / "cloud.xyz"))


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb", "npy", "npz"])
def test_empty_file(tmp_path, ext):
    (tmp_path / f"empty.{ext}").write_bytes(b"")
    err = PointCloudError if ext in ("npy", "npz") else MeshError
    with pytest.raises(err, match="file is empty"):
        load_object(str(tmp_path / f"empty.{ext}"))


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb", "off", "npy", "npz"])
def test_garbage_bytes(tmp_path, ext):
    (tmp_path / f"junk.{ext}").write_bytes(b"\x00\x13\xffgarbage" * 40)
    err = PointCloudError if ext in ("npy", "npz") else MeshError
    with pytest.raises(err, match=r"junk\.%s: (could not read|file holds no geometry)" % ext):
        load_object(str(tmp_path / f"junk.{ext}"))


def test_obj_with_no_faces_or_points(tmp_path):
    (tmp_path / "comment.obj").write_text("# nothing here\n")
    with pytest.raises(MeshError, match="no geometry"):
        load_object(str(tmp_path / "comment.obj"))


def test_bad_cloud_files(tmp_path, sphere_cloud):
    points, normals = sphere_cloud
    bad = np.hstack([points, normals])
    bad[7, 0] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    with pytest.raises(PointCloudError, match=r"nan\.npy: points contain NaN/inf in rows \[7\]"):
        load_object(str(tmp_path / "nan.npy"))
    zero = np.hstack([points, normals])
    zero[9, 3:] = 0.0
    np.save(tmp_path / "zero.npy", zero)
    with pytest.raises(PointCloudError, match=r"zero\.npy: normals have zero length in rows \[9\]"):
        load_object(str(tmp_path / "zero.npy"))
    np.save(tmp_path / "wide.npy", np.zeros((10, 4)))
    with pytest.raises(PointCloudError, match=r"\(m, 3\) points or \(m, 6\).*got \(10, 4\)"):
        load_object(str(tmp_path / "wide.npy"))
    np.savez(tmp_path / "keys.npz", xyz=points)
    with pytest.raises(PointCloudError, match=r"needs key 'points'.*keys found: \['xyz'\]"):
        load_object(str(tmp_path / "keys.npz"))
    np.savez(tmp_path / "mismatch.npz", points=points, normals=normals[:-1])
    with pytest.raises(PointCloudError, match="same number of rows"):
        load_object(str(tmp_path / "mismatch.npz"))
    np.save(tmp_path / "few.npy", np.hstack([points, normals])[:6])
    with pytest.raises(PointCloudError, match="6 points given; need at least 10"):
        load_object(str(tmp_path / "few.npy"))
    np.save(tmp_path / "few3.npy", points[:3])  # too few to estimate normals: same error
    with pytest.raises(PointCloudError, match="3 points given; need at least 10"):
        load_object(str(tmp_path / "few3.npy"))
    np.save(tmp_path / "same.npy", np.tile([[0.01, 0.02, 0.03, 0, 0, 1.0]], (50, 1)))
    with pytest.raises(PointCloudError, match="after dropping 49 duplicates"):
        load_object(str(tmp_path / "same.npy"))
