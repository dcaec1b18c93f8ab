"""Self-collision: the sphere cover of the hand links, its pair rules, and the MuJoCo C check.

MJX compiles slowly, so each built-in hand compiles ONE batched function (sphere centres and pair
distances of a batch of configurations, module fixture); the gradient and float32 checks compile
once more, for the Allegro hand only.
"""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gpis_jax.errors import OptionError
from hands import collision
from hands.collision import (
    build_self_collision, describe_self_collision, pair_distances, self_penetration_mujoco, sphere_centres_world,
)
from hands.kinematics import builtin_hands, load_hand
from hands.spec import ASSETS_DIR

SAMPLES = 300  # random configurations per hand for the sphere-vs-MuJoCo comparison
DRIVEN_IN = {  # Allegro: index abducted toward the middle finger, middle toward the index, both curled
    "ffj0": -0.47, "ffj1": 0.5, "ffj2": 0.6, "ffj3": 0.5, "mfj0": 0.47, "mfj1": 0.5, "mfj2": 0.6, "mfj3": 0.5,
}


def _random_rotation(rng):
    quat = rng.normal(size=4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat / np.linalg.norm(quat))
    return mat.reshape(3, 3)


@pytest.fixture(scope="module")
def hands():
    return {name: load_hand(name) for name in builtin_hands()}


@pytest.fixture(scope="module")
def evaluate(hands):
    """Per hand: one jitted, vmapped (palm_pos, palm_rot, q) -> (centres (B, S, 3), distances (B, K))."""
    cache = {}

    def get(name):
        if name not in cache:
            hand = hands[name]
            spheres = build_self_collision(hand)

            def one(palm_pos, palm_rot, q):
                centres = sphere_centres_world(hand, spheres, palm_pos, palm_rot, q)
                return centres, pair_distances(centres, spheres)

            cache[name] = jax.jit(jax.vmap(one))
        return cache[name]

    return get


def _at_palm(evaluate, name, q, palm_pos=None, palm_rot=None):
    """Centres (B, S, 3) and distances (B, K) of B <= SAMPLES configurations (padded to SAMPLES
    rows, so each hand's function compiles once); palm at the origin unless given."""
    q = np.atleast_2d(q)
    count = len(q)
    palm_pos = np.zeros((count, 3)) if palm_pos is None else palm_pos
    palm_rot = np.broadcast_to(np.eye(3), (count, 3, 3)) if palm_rot is None else palm_rot
    pad = SAMPLES - count
    assert pad >= 0
    arrays = [np.concatenate([x, np.repeat(x[:1], pad, axis=0)]) for x in (palm_pos, palm_rot, q)]
    centres, distances = evaluate(name)(*(jnp.asarray(x) for x in arrays))
    return np.asarray(centres)[:count], np.asarray(distances)[:count]


def _q_of(hand, values: dict) -> np.ndarray:
    q = np.round(np.asarray(hand.q_star, float), 6)
    for joint, value in values.items():
        q[hand.joint_names.index(joint)] = value
    return q


def _body_id(hand, name):
    return mujoco.mj_name2id(hand.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)


# --------------------------------------------------------------------------------- the cover

def _inside_geom(model, geom, rng, count):
    """``count`` uniform random points inside a box or capsule geom, in the geom frame."""
    kind, size = model.geom_type[geom], model.geom_size[geom]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return rng.uniform(-size, size, size=(count, 3))
    assert kind == mujoco.mjtGeom.mjGEOM_CAPSULE, "the built-in hands use boxes and capsules only"
    radius, half = size[0], size[1]
    points = rng.uniform([-radius, -radius, -half - radius], [radius, radius, half + radius], size=(8 * count, 3))
    axial = np.clip(points[:, 2], -half, half)
    inside = np.linalg.norm(points - np.stack([0 * axial, 0 * axial, axial], 1), axis=1) <= radius
    return points[inside][:count]


@pytest.mark.parametrize("name", builtin_hands())
def test_spheres_cover_every_link_geom(hands, name):
    """Random points inside each box / capsule lie in the union of its body's spheres (boxes:
    exactly; capsules: within the documented waist tolerance), and the spheres of a box reach no
    farther out than its largest documented bulge ``R - min_i s_i``."""
    hand = hands[name]
    model, spheres = hand.mj_model, build_self_collision(hand)
    rng = np.random.default_rng(3)
    body, geom_of = np.asarray(spheres.body), np.asarray(spheres.geom)
    covers = {g["name"]: g for g in describe_self_collision(hand)["geoms"]}
    assert sorted(set(spheres.geom)) == collision.colliding_link_geoms(model)
    for geom in collision.colliding_link_geoms(model):
        rot = collision._quat_to_mat(model.geom_quat[geom])
        local = _inside_geom(model, geom, rng, 3000)
        points = model.geom_pos[geom] + local @ rot.T  # body frame
        own = body == model.geom_bodyid[geom]
        gap = np.linalg.norm(points[:, None] - spheres.offset[own][None], axis=2) - spheres.radius[own][None]
        outside = gap.min(axis=1)
        size = model.geom_size[geom]
        if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX:
            assert outside.max() <= 1e-12, (model.geom(geom).name, outside.max())
            # no sphere reaches farther from the box than the documented worst bulge
            cells = covers[model.geom(geom).name]["cells"]
            radius, bulge = collision.box_bulges(size, cells)
            mine = geom_of == geom
            assert mine.sum() == np.prod(cells) and np.allclose(spheres.radius[mine], radius)
            centre_local = (spheres.offset[mine] - model.geom_pos[geom]) @ rot
            directions = rng.normal(size=(200, 3))
            directions /= np.linalg.norm(directions, axis=1, keepdims=True)
            surface = (centre_local[:, None] + radius * directions[None]).reshape(-1, 3)
            beyond = np.linalg.norm(np.maximum(np.abs(surface) - size, 0.0), axis=1)
            assert beyond.max() <= radius - np.min(size / np.asarray(cells)) + 1e-12
            assert beyond.max() <= max(bulge) + 1e-12
        else:
            tolerance = collision.CAPSULE_TOLERANCE * size[0]
            assert outside.max() <= tolerance + 1e-12, (model.geom(geom).name, outside.max(), tolerance)
            assert collision.CAPSULE_TOLERANCE < 0.032
            # capsule spheres have the capsule's radius and stay inside it
            mine = geom_of == geom
            assert np.allclose(spheres.radius[mine], size[0])
            spacing = np.diff(np.sort(((spheres.offset[mine] - model.geom_pos[geom]) @ rot)[:, 2]))
            assert spacing.max() <= collision.CAPSULE_SPACING * size[0] + 1e-12


@pytest.mark.parametrize("name", builtin_hands())
def test_sphere_model_is_modest_and_pairs_are_well_formed(hands, name):
    hand = hands[name]
    spheres = build_self_collision(hand)
    assert build_self_collision(hand) is spheres  # cached per hand
    pairs = spheres.pair_index
    body = np.asarray(spheres.body)
    assert spheres.offset.shape == (spheres.num_spheres, 3) and spheres.radius.shape == (spheres.num_spheres,)
    assert not spheres.offset.flags.writeable
    assert spheres.num_spheres <= 120 and 0 < spheres.num_pairs
    assert np.all(pairs[:, 0] < pairs[:, 1]) and len(set(spheres.pairs)) == len(spheres.pairs)
    assert np.all(body[pairs[:, 0]] != body[pairs[:, 1]])  # different bodies only
    excluded = set(spheres.excluded_body_pairs)
    checked = {collision._body_pair(int(a), int(b)) for a, b in zip(body[pairs[:, 0]], body[pairs[:, 1]])}
    assert not checked & excluded
    # every sphere pair of every non-excluded body pair is checked
    bodies = sorted(set(spheres.body))
    wanted = sum(int(np.sum(body == a)) * int(np.sum(body == b))
                 for i, a in enumerate(bodies) for b in bodies[i + 1:] if (a, b) not in excluded)
    assert spheres.num_pairs == wanted
    # fingers: -1 exactly on bodies welded to the palm
    weld = hand.mj_model.body_weldid
    assert all((f == -1) == (weld[b] == weld[1]) for b, f in zip(spheres.body, spheres.finger))


@pytest.mark.parametrize("name", builtin_hands())
def test_exclusions_have_parent_child_and_never_two_fingertips(hands, name):
    hand = hands[name]
    model, spheres = hand.mj_model, build_self_collision(hand)
    excluded = set(spheres.excluded_body_pairs)
    info = describe_self_collision(hand)
    bodies = sorted(set(spheres.body))
    names = {b: model.body(b).name for b in bodies}
    parent_child = {tuple(pair) for pair in info["excluded"]["parent_child"]}
    for b in bodies:
        parent = int(model.body_parentid[b])
        if parent in bodies:
            assert collision._body_pair(b, parent) in excluded
            assert tuple(sorted((names[b], names[parent]), key=lambda n: _body_id(hand, n))) in parent_child
    assert info["excluded"]["mjcf_exclude"] == []  # the built-in MJCFs have no <exclude>
    tips = set(hand.tip_body_ids)
    for a, b in excluded:
        assert not (a in tips and b in tips), (names[a], names[b])
    # rule (c) pairs overlap (spheres) at q* and at q = 0, and are reported by name with real gaps
    touching = info["excluded"]["touching_at_rest"]
    assert [row[:2] for row in info["touching_at_rest_real_gap_m"]] == touching
    rest = collision._rest_postures(hand)
    for a_name, b_name in touching:
        a, b = _body_id(hand, a_name), _body_id(hand, b_name)
        assert collision._body_pair(a, b) in excluded
        for q in rest:
            centres = collision._centres_host(model, hand.qpos_adr, np.asarray(spheres.body), spheres.offset, q)
            on_a, on_b = np.asarray(spheres.body) == a, np.asarray(spheres.body) == b
            gap = (np.linalg.norm(centres[on_a][:, None] - centres[on_b][None], axis=2)
                   - spheres.radius[on_a][:, None] - spheres.radius[on_b][None])
            assert gap.min() < 0
    # the fingers' links are all checked against the other fingers' links
    finger = dict(zip(spheres.body, spheres.finger))
    for a, b in excluded:
        if finger[a] >= 0 and finger[b] >= 0:
            assert finger[a] == finger[b], (names[a], names[b])


def test_mjcf_exclude_pairs_are_not_checked(tmp_path):
    """A ``<contact><exclude>`` in the MJCF removes that body pair from the sphere model and from
    the MuJoCo check (rule b)."""
    shutil.copy(ASSETS_DIR / "allegro.toml", tmp_path / "allegro.toml")
    text = (ASSETS_DIR / "allegro.xml").read_text()
    exclude = '<contact><exclude body1="ff_medial" body2="mf_medial"/></contact>\n</mujoco>'
    (tmp_path / "allegro.xml").write_text(text.replace("</mujoco>", exclude))
    hand = load_hand(tmp_path / "allegro.toml")
    spheres = build_self_collision(hand)
    pair = collision._body_pair(_body_id(hand, "ff_medial"), _body_id(hand, "mf_medial"))
    assert pair in spheres.excluded_body_pairs
    assert describe_self_collision(hand)["excluded"]["mjcf_exclude"] == [["ff_medial", "mf_medial"]]
    body = np.asarray(spheres.body)
    pairs = {collision._body_pair(int(body[i]), int(body[j])) for i, j in spheres.pairs}
    assert pair not in pairs
    assert collision._body_pair(_body_id(hand, "ff_distal"), _body_id(hand, "mf_distal")) in pairs
    # driven in, the medial links penetrate (next test) but no longer count; the distal ones do
    depth, worst = self_penetration_mujoco(hand, _q_of(hand, DRIVEN_IN)[None])
    assert depth[0] > 0 and worst[0] != ("ff_medial", "mf_medial")


# ------------------------------------------------------------------------------ at rest, driven in

@pytest.mark.parametrize("name", builtin_hands())
def test_q_star_is_free_of_self_collision(hands, evaluate, name):
    hand = hands[name]
    rest = collision._rest_postures(hand)
    _, distances = _at_palm(evaluate, name, rest)
    assert distances[0].min() > 0  # q*: no checked sphere pair overlaps
    assert distances[1].min() > 0  # q = 0 (clipped) neither, on the built-in hands
    info = describe_self_collision(hand)
    assert info["min_pair_distance_at_rest_m"]["q_star"] == pytest.approx(distances[0].min(), abs=1e-9)
    depth, worst = self_penetration_mujoco(hand, rest)
    assert depth[0] < 1e-3 and depth[1] < 1e-3, (depth, worst)
    # ... while the real geoms DO penetrate there once nothing is excluded (touching by design)
    all_depth, _ = self_penetration_mujoco(hand, rest, exclude=[])
    assert all_depth[0] > 1e-3


def test_fingers_driven_into_each_other_are_flagged_by_both(hands, evaluate):
    """Allegro index and middle abducted toward each other at their limits: MuJoCo finds the
    medial links 25 mm deep in each other, the spheres 35 mm (the sphere model over-approximates
    the boxes; it agrees within 0-15 mm here)."""
    hand = hands["allegro"]
    spheres = build_self_collision(hand)
    q = _q_of(hand, DRIVEN_IN)
    depth, worst = self_penetration_mujoco(hand, q[None])
    assert depth[0] > 5e-3 and worst[0] == ("ff_medial", "mf_medial")
    _, distances = _at_palm(evaluate, "allegro", q)
    assert distances[0].min() < 0
    body = np.asarray(spheres.body)
    pairs = spheres.pair_index
    a, b = _body_id(hand, "ff_medial"), _body_id(hand, "mf_medial")
    mine = ((body[pairs[:, 0]] == a) & (body[pairs[:, 1]] == b)) | ((body[pairs[:, 0]] == b) & (body[pairs[:, 1]] == a))
    sphere_depth = -distances[0][mine].min()
    assert depth[0] - 1e-3 <= sphere_depth <= depth[0] + 0.015, (sphere_depth, depth[0])
    # the deepest sphere overlap is between index and middle links too
    deepest = pairs[np.argmin(distances[0])]
    assert {spheres.finger[deepest[0]], spheres.finger[deepest[1]]} == {0, 1}


@pytest.mark.parametrize("name", builtin_hands())
def test_spheres_flag_every_real_penetration_and_agree_in_magnitude(hands, evaluate, name):
    """On random configurations the sphere model misses no MuJoCo penetration deeper than 1 mm
    (the cover contains the boxes; capsule waists are < 0.4 mm deep): its deepest overlap is at
    least the MuJoCo depth up to 15 mm, beyond which pairwise sphere overlaps saturate (a thumb
    50 mm inside the palm shows as about 40 mm). Where MuJoCo finds 5-20 mm the spheres are
    deeper by a median of 7-10 mm (the boxes' bulges)."""
    hand = hands[name]
    rng = np.random.default_rng(11)
    lower, upper = np.asarray(hand.q_lower, float), np.asarray(hand.q_upper, float)
    q = rng.uniform(lower, upper, size=(SAMPLES, hand.dof))
    depth, worst = self_penetration_mujoco(hand, q)
    _, distances = _at_palm(evaluate, name, q)
    sphere_depth = np.maximum(-distances.min(axis=1), 0.0)
    real = depth > 1e-3
    assert real.sum() > 20  # random postures collide often
    shortfall = np.minimum(depth[real], 0.015) - sphere_depth[real]
    assert shortfall.max() < 5e-4, shortfall.max()
    band = (depth > 5e-3) & (depth < 0.02)
    excess = sphere_depth[band] - depth[band]
    assert 0.003 < np.median(excess) < 0.015, np.median(excess)
    assert np.corrcoef(sphere_depth[real], depth[real])[0, 1] > 0.7
    assert all((w is None) == (d == 0) for w, d in zip(worst, depth))


def test_self_penetration_mujoco_is_fast_and_checks_shapes(hands):
    import time

    hand = hands["leap"]
    q = np.random.default_rng(0).uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper), size=(400, hand.dof))
    self_penetration_mujoco(hand, q[:2])  # builds and caches the model copy
    start = time.perf_counter()
    depth, worst = self_penetration_mujoco(hand, q)
    assert time.perf_counter() - start < 1.0
    assert depth.shape == (400,) and len(worst) == 400 and np.all(depth >= 0)
    assert hand.mj_model.geom_contype[1] == 2  # the hand's own model is untouched
    with pytest.raises(OptionError, match="shape"):
        self_penetration_mujoco(hand, q[:, :3])
    with pytest.raises(OptionError, match="bodies: world, palm"):
        self_penetration_mujoco(hand, q[:2], exclude=[("palm", "nonsense")])


# ------------------------------------------------------------------------- JAX: frames, grad, dtype

def test_centres_match_mujoco_c_and_move_rigidly_with_the_palm(hands, evaluate):
    hand = hands["leap"]
    spheres = build_self_collision(hand)
    rng = np.random.default_rng(5)
    q = rng.uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper), size=(4, hand.dof))
    palm_pos = rng.uniform(-0.3, 0.3, size=(4, 3))
    palm_rot = np.stack([_random_rotation(rng) for _ in range(4)])
    centres_palm, distances_palm = _at_palm(evaluate, "leap", q)
    centres, distances = _at_palm(evaluate, "leap", q, palm_pos, palm_rot)
    for b in range(4):
        host = collision._centres_host(hand.mj_model, hand.qpos_adr, np.asarray(spheres.body), spheres.offset, q[b])
        np.testing.assert_allclose(centres_palm[b], host, atol=1e-12)
        np.testing.assert_allclose(centres[b], palm_pos[b] + host @ palm_rot[b].T, atol=1e-12)
    np.testing.assert_allclose(distances, distances_palm, atol=1e-12)  # palm-pose invariant
    pairs = spheres.pair_index
    expected = (np.linalg.norm(centres[:, pairs[:, 0]] - centres[:, pairs[:, 1]], axis=2)
                - spheres.radius[pairs[:, 0]] - spheres.radius[pairs[:, 1]])
    np.testing.assert_allclose(distances, expected, atol=1e-12)


def test_gradient_of_the_smallest_pair_distance_matches_finite_differences(hands, evaluate):
    hand = hands["allegro"]
    spheres = build_self_collision(hand)
    q = _q_of(hand, DRIVEN_IN) + np.random.default_rng(2).uniform(-0.05, 0.05, size=hand.dof)

    def smallest(angles):
        centres = sphere_centres_world(hand, spheres, jnp.zeros(3), jnp.eye(3), angles)
        return jnp.min(pair_distances(centres, spheres))

    grad = np.asarray(jax.jit(jax.grad(smallest))(jnp.asarray(q)))
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 1e-3
    step = 1e-6
    stencil = np.concatenate([q + step * np.eye(hand.dof), q - step * np.eye(hand.dof)])
    _, distances = _at_palm(evaluate, "allegro", stencil)
    _, at_q = _at_palm(evaluate, "allegro", q)
    order = np.sort(at_q[0])
    assert order[1] - order[0] > 1e-4  # a unique smallest pair: min is smooth within the stencil
    smallest_fd = distances.min(axis=1)
    fd = (smallest_fd[:hand.dof] - smallest_fd[hand.dof:]) / (2 * step)
    np.testing.assert_allclose(grad, fd, atol=1e-6)
    # untouched fingers (ring, thumb) do not move the index/middle overlap
    assert np.all(grad[8:] == 0)


def test_pair_distance_gradient_is_finite_for_coincident_centres(hands):
    spheres = build_self_collision(hands["dora"])
    i, j = spheres.pairs[0]
    centres = jnp.asarray(np.random.default_rng(0).normal(size=(spheres.num_spheres, 3)))
    centres = centres.at[j].set(centres[i])
    value, grad = jax.value_and_grad(lambda c: pair_distances(c, spheres)[0])(centres)
    assert float(value) == pytest.approx(-(spheres.radius[i] + spheres.radius[j]))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_float32_inputs_give_float32_results_close_to_float64(hands, evaluate):
    hand = hands["allegro"]
    spheres = build_self_collision(hand)
    q = _q_of(hand, DRIVEN_IN)
    rng = np.random.default_rng(4)
    palm_pos, palm_rot = rng.uniform(-0.3, 0.3, size=3), _random_rotation(rng)

    def one(p, r, angles):
        centres = sphere_centres_world(hand, spheres, p, r, angles)
        return centres, pair_distances(centres, spheres)

    centres32, distances32 = jax.jit(one)(*(jnp.asarray(x, jnp.float32) for x in (palm_pos, palm_rot, q)))
    assert centres32.dtype == jnp.float32 and distances32.dtype == jnp.float32
    centres64, distances64 = _at_palm(evaluate, "allegro", q, palm_pos[None], palm_rot[None])
    np.testing.assert_allclose(np.asarray(centres32), centres64[0], atol=2e-6)
    np.testing.assert_allclose(np.asarray(distances32), distances64[0], atol=5e-6)
    assert np.sign(float(distances32.min())) == np.sign(distances64.min())
