"""The NumPy reference plan (benchmarks/numpy_reference.py) as an oracle of the JAX planner, float64.

From the same start, the JAX planner (``planners.planner.plan_trace``, paper config, float64 via
conftest) and the independent NumPy/MuJoCo-C reference agree over 100 steps, for dora (8 DoF) and
allegro (16 DoF) x teacan, in palm pose, q, fingertips, attractors, normals and the termination
errors, to ``TOL`` = 1e-8 (m, rad, unit normals; measured: at most 3e-10, on allegro's long-running
start; 1e-11 on the three others). One start per hand runs all 100 steps with joints at their
limits, one converges (the termination test fires at the same step). dora runs ``plan_trace`` whole
(the JAX ray-rule start too); allegro runs the loop ``plan_trace`` runs (the same compiled program)
from the reference's start state, to keep this file within 20 s of CPU on the 2-core machine: a
second hand's JAX start compiles for about 4 s more (to run it whole, build allegro's traces with
``pl.plan_trace`` as dora's; it agrees as well, measured).

Why these starts, and why a tolerance is meaningful only on them: the paper's planner amplifies
rounding on many starts. On a 6 x 6 grid of teacan starts, the reference started 1e-15 m away from
itself ends 100 steps later up to 0.2 m / rad apart on about half of dora's 26 long-running starts;
allegro's starts mostly converge within 50 steps, and 7 of the 9 that run 100 steps on an 8 x 8
grid part by 7e-5 to 0.3 from a 1e-14 m change. The JAX and NumPy programs round differently at
every step, so on those starts they part as much, whatever the implementation (measured: the
JAX-vs-NumPy gap and the NumPy-vs-perturbed-NumPy gap grow alike, from 1e-16 at the start, smoothly,
without a jump at any joint-limit switch). The starts below are well conditioned, and
:func:`test_the_chosen_starts_are_well_conditioned` keeps them so: if a change of the planner
makes one sensitive, that test says so before the agreement test fails for no fault of either side.
"""

import dataclasses
import sys
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is not an installed package
    sys.path.insert(0, str(ROOT))

from benchmarks import numpy_reference as ref  # noqa: E402
from gpis_jax.pipeline import fit_object  # noqa: E402
from hands.kinematics import load_hand  # noqa: E402
from planners import planner as pl  # noqa: E402
from planners.config import Config, paper_method  # noqa: E402

TOL = 1e-8
STEPS = 100
PAPER = paper_method(Config())
# (azimuth, polar) of paper-grid starts (planners.grid.grid_angles; 6 x 6, allegro's long-running one 8 x 8):
# per hand one that runs the 100 steps, one that converges
STARTS = {
    "dora": {"running": (5 * np.pi / 3, -np.pi / 10), "converging": (0.0, -np.pi / 2)},
    "allegro": {"running": (0.0, -np.pi / 14), "converging": (np.pi / 3, -np.pi / 10)},
}


@pytest.fixture(scope="module")
def teacan():
    return fit_object("teacan", PAPER.gpis)


def jax_start(reference_state):
    """The JAX planner's state for a reference start (its attractors included), as ``init_state`` makes it."""
    n, dtype = len(reference_state.attractors), jnp.float64
    fields = dict(palm_pos=reference_state.palm_pos, palm_rot=reference_state.palm_rot, q=reference_state.q,
                  attractors=reference_state.attractors, window_palm_pos=reference_state.palm_pos,
                  window_q=reference_state.q, window_attractors=reference_state.attractors)
    fields = {name: jnp.asarray(value, dtype) for name, value in fields.items()}
    fields.update(steps=jnp.zeros((), jnp.int32), done=jnp.zeros((), bool), reason=jnp.zeros((), jnp.int32),
                  position_error=jnp.full((n,), jnp.inf, dtype), normal_error=jnp.full((n,), jnp.pi, dtype),
                  surface_error=jnp.full((n,), jnp.inf, dtype), best_residual=jnp.full((), jnp.inf, dtype),
                  best_step=jnp.zeros((), jnp.int32))
    assert set(fields) == set(pl.PlannerState._fields), "PlannerState changed: update jax_start"
    # committed to the device, as plan_trace's state is: the compiled loop is then reused, not compiled anew
    return jax.device_put(pl.PlannerState(**fields), jax.devices()[0])


def jax_trace(problem, reference, start, config):
    """``(final, infos)`` of the loop ``planners.planner.plan_trace`` runs (``planners.planner._trace``,
    the same compiled program) from the reference's start state: the JAX start is not compiled."""
    with jax.default_matmul_precision("highest"):  # as plan_trace: the same compiled loop
        state = jax_start(ref.reference_init(reference, *start, config))
        return jax.tree_util.tree_map(np.asarray, pl._trace(state, problem, config, STEPS))


class Case(NamedTuple):
    name: str
    problem: pl.Problem
    reference: ref.ReferenceProblem
    starts: dict  # kind -> (palm_pos (3,), palm_rot (3, 3))
    traces: dict  # kind -> JAX (final state, StepInfo over the steps)
    plans: dict  # kind -> ref.ReferenceTrajectory


@pytest.fixture(scope="module", params=["dora", "allegro"])
def case(request, teacan):
    """Per hand (a :class:`Case`): the JAX and reference problems, the JAX traces and the reference
    plans of both starts. dora's traces are ``plan_trace`` whole (the JAX start, ray rule included,
    against the reference's), allegro's the loop ``plan_trace`` runs, started from the reference's
    start state (compiling a second hand's JAX start would cost about 4 s more; module docstring)."""
    hand = load_hand(request.param)
    problem = pl.make_problem(hand, teacan.model, teacan.samples.points, jnp.float64)
    reference = ref.reference_problem(hand, teacan.model, teacan.samples.points)
    starts = {kind: ref.grid_start(reference, *angles) for kind, angles in STARTS[request.param].items()}
    if request.param == "dora":
        traces = {kind: pl.plan_trace(problem, *start, PAPER.planner, STEPS) for kind, start in starts.items()}
    else:
        traces = {kind: jax_trace(problem, reference, start, PAPER.planner) for kind, start in starts.items()}
    plans = {kind: ref.reference_plan(reference, *start, PAPER.planner, STEPS) for kind, start in starts.items()}
    return Case(request.param, problem, reference, starts, traces, plans)


def deviations(trajectory, final, infos):
    """Largest |NumPy - JAX| per quantity over the 100 steps (and the final state)."""
    steps = trajectory.infos
    return {
        "palm_pos": np.abs(trajectory.palm_pos[-1] - final.palm_pos).max(),
        "palm_rot": np.abs(trajectory.palm_rot[-1] - final.palm_rot).max(),
        "q": max(np.abs(steps.q - infos.q).max(), np.abs(trajectory.q[-1] - final.q).max()),
        "attractors": max(np.abs(steps.attractors - infos.attractors).max(),
                          np.abs(trajectory.attractors[-1] - final.attractors).max()),
        "tip_pos": np.abs(steps.tip_pos - infos.tip_pos).max(),  # carries the palm pose of every step
        "tip_normal": np.abs(steps.tip_normal - infos.tip_normal).max(),
        "attractor_normals": np.abs(steps.attractor_normals - infos.attractor_normals).max(),
        "position_error": np.abs(steps.position_error - infos.position_error).max(),
        "normal_error": np.abs(steps.normal_error - infos.normal_error).max(),
        "surface_error": np.abs(steps.surface_error - infos.surface_error).max(),
    }


@pytest.mark.parametrize("kind", ["running", "converging"])
def test_numpy_reference_follows_the_jax_plan_for_100_steps(case, kind):
    name, reference = case.name, case.reference
    final, infos = case.traces[kind]
    trajectory = case.plans[kind]
    worst = deviations(trajectory, final, infos)
    assert max(worst.values()) < TOL, f"{name} {kind}: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
    assert (trajectory.final.reason, trajectory.final.steps) == (int(final.reason), int(final.steps))
    if kind == "running":  # the whole 100 steps move, and the joint-limit rule acts
        assert int(final.reason) == pl.RUNNING and int(final.steps) == STEPS
        at_limit = (infos.q <= reference.hand.q_lower + PAPER.planner.joint_limit_margin) | (
            infos.q >= reference.hand.q_upper - PAPER.planner.joint_limit_margin)
        assert at_limit.any(), "no joint reached a limit: the null-space joint-limit rule is untested"
        assert np.linalg.norm(trajectory.palm_pos[-1] - trajectory.palm_pos[0]) > 0.05  # the palm travelled
    else:
        assert int(final.reason) == pl.CONVERGED and int(final.steps) < STEPS


def test_the_chosen_starts_are_well_conditioned(case):
    """The reference from a start moved 1e-14 m stays within TOL / 10 of itself over the 100 steps."""
    name, reference = case.name, case.reference
    for kind, (palm_pos, palm_rot) in case.starts.items():
        a = case.plans[kind]
        b = ref.reference_plan(reference, palm_pos + 1e-14, palm_rot, PAPER.planner, STEPS)
        gap = max(np.abs(a.q - b.q).max(), np.abs(a.attractors - b.attractors).max(),
                  np.abs(a.palm_pos - b.palm_pos).max())
        assert gap < TOL / 10, (f"{name} {kind}: a 1e-14 m start change moves the plan by {gap:.1e}: "
                                "pick a better-conditioned start")


@pytest.mark.parametrize("gain, factor", [("beta", 1.1), ("alpha", 1.1), ("k_tan", 1.1), ("k_nml", 1.1)])
def test_a_mismatched_gain_breaks_the_agreement(case, gain, factor):
    """A gain changed by 10% in one of the two (here the reference) moves it far outside TOL."""
    final, infos = case.traces["running"]
    config = dataclasses.replace(PAPER.planner, **{gain: getattr(PAPER.planner, gain) * factor})
    worst = deviations(ref.reference_plan(case.reference, *case.starts["running"], config, STEPS), final, infos)
    assert max(worst.values()) > 1e3 * TOL, f"{case.name}: {gain} x {factor}: only {max(worst.values()):.1e} apart"


def test_a_mismatched_beta_on_the_jax_side_breaks_it_too(case):
    config = dataclasses.replace(PAPER.planner, beta=PAPER.planner.beta * 1.1)  # a traced gain: no recompilation
    final, infos = jax_trace(case.problem, case.reference, case.starts["running"], config)
    worst = deviations(case.plans["running"], final, infos)
    assert max(worst.values()) > 1e3 * TOL


def test_reference_gpis_derivatives_match_finite_differences(teacan):
    gpis = ref.reference_gpis(teacan.model)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 3)) * 0.3
    x[0] = gpis.train_x[3] + 1e-3  # near a training point, where r is small
    y, dy_dx = ref.gpis_mean_and_jacobian(gpis, x)
    h = 1e-6
    mean = lambda points: ref.gpis_mean_and_jacobian(gpis, points)[0]  # noqa: E731
    numeric = np.stack([(mean(x + h * e) - mean(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(dy_dx, numeric, rtol=0, atol=1e-6 * np.abs(dy_dx).max())
    points = gpis.centre + gpis.scale * x
    np.testing.assert_allclose(ref.gpis_value(gpis, points), y[:, 0], rtol=0, atol=1e-12)
    surface = ref.surface_derivatives(gpis, points)  # dn/dp maps into the tangent plane
    np.testing.assert_allclose(np.einsum("pi,pij->pj", surface.normal, surface.dn_dp), 0.0, atol=1e-9)


def test_reference_hand_jacobian_matches_finite_differences(case):
    hand = case.reference.hand
    palm_pos, palm_rot = case.starts["running"]
    q = 0.5 * (hand.q_lower + hand.q_upper) + 0.1
    tip_pos, _, jacobian = ref.fingertip_frames_and_jacobian(hand, palm_pos, palm_rot, q)
    jacobian = jacobian.reshape(6 * len(tip_pos), -1)  # Eq. 49
    n, h = len(tip_pos), 1e-7

    def frames(u):  # tip positions and frames after applying the twist/joint step u (6 + dof,)
        rot = ref.so3_exp(u[3:6]) @ palm_rot
        pos, _, _ = ref.fingertip_frames_and_jacobian(hand, palm_pos + u[:3], rot, q + u[6:])
        return pos, rot @ hand.data.site_xmat[hand.sites].reshape(n, 3, 3)

    _, tip_rot = frames(np.zeros(jacobian.shape[1]))
    for k in range(jacobian.shape[1]):
        step = np.zeros(jacobian.shape[1])
        step[k] = h
        (plus, rot_plus), (minus, rot_minus) = frames(step), frames(-step)
        spin = np.einsum("nij,nkj->nik", (rot_plus - rot_minus) / (2 * h), tip_rot)  # dR/du R^T
        angular = np.stack([spin[:, 2, 1], spin[:, 0, 2], spin[:, 1, 0]], axis=1)
        numeric = np.concatenate([(plus - minus) / (2 * h), angular], axis=1).reshape(-1)
        np.testing.assert_allclose(jacobian[:, k], numeric, rtol=0, atol=1e-7)


def test_reference_refuses_beyond_the_paper_terms(case):
    with pytest.raises(ValueError, match="collision_gain = 0.5 .*opposition_gain.*attractor_init = 'opposed'"):
        ref.reference_plan(case.reference, *case.starts["running"], Config().planner, 1)

