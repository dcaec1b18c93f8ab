"""Greedy residual sampling of the GPIS training samples (``[gpis] sampling = "residual"``)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from gpis_jax import gpis as gp
from gpis_jax import residual_samples as rs
from gpis_jax.errors import ConfigError, OptionError
from gpis_jax.fidelity import fidelity
from gpis_jax.objects import candidate_pool, dense_samples, load_object
from gpis_jax.pipeline import fit_object, inside_test, training_samples
from gpis_jax.samples import farthest_point_subsample
from planners.config import config_from_dict, load_config


@pytest.fixture(scope="module")
def box():
    return load_object("box")


def test_padded_fit_predicts_as_the_ordinary_fit(box):
    """``fit(..., padded=)`` (the rounds' fits) carries zero-weight filler rows so that one compiled
    program serves every round; it must predict what the unpadded fit of the same samples predicts
    (float64), and report the same fit; fewer rows than samples is an error."""
    with gp.float64_scope():
        config = gp.GPISConfig(interior="deepest")
        points, normals = candidate_pool(box, 60, seed=0)
        idx = farthest_point_subsample(points, 40, seed=0)
        padded, padded_report = gp.fit(points[idx], normals[idx], config, padded=60)
        plain, plain_report = gp.fit(points[idx], normals[idx], config)
        assert padded_report == plain_report
        with pytest.raises(OptionError, match="padded = 30"):
            gp.fit(points[idx], normals[idx], config, padded=30)
        assert padded.train_x.shape == (60 + 15, 3) and int(padded.num_surface) == 40
        queries = points[::97]
        for p in queries:
            np.testing.assert_allclose(gp.mean(padded, p), gp.mean(plain, p), rtol=1e-7, atol=1e-9)


def test_residual_samples_are_pool_points_and_start_from_the_farthest_ones(box):
    config = gp.GPISConfig(sampling="residual", residual_start=0.5, residual_rounds=3)
    points, normals = candidate_pool(box, 40, seed=2)
    samples = rs.residual_samples(points, normals, 40, config, seed=2)
    assert samples.points.shape == (40, 3)
    index = [int(np.flatnonzero(np.all(points == p, axis=1))[0]) for p in samples.points]  # every sample is a pool point
    np.testing.assert_array_equal(index[:20], farthest_point_subsample(points, 20, seed=2))
    np.testing.assert_allclose(samples.normals, normals[index], atol=1e-12)
    assert len(set(index)) == 40
    again = rs.residual_samples(points, normals, 40, config, seed=2)
    np.testing.assert_array_equal(again.points, samples.points)  # deterministic


def test_residual_rounds_put_samples_where_the_even_spread_errs(box):
    """The rounds add samples where the fit's normals are wrong: on the box (4 mm fillets) the
    mean normal error at 2,000 held-out surface samples drops below the even spread's at the same
    count, and at 100 samples below issue 12's 5 deg for convex shapes (measured 5.7 -> 4.0)."""
    held_out = dense_samples(box, 2000)
    errors = {}
    with gp.float64_scope():
        for sampling in ("farthest", "residual"):
            config = gp.GPISConfig(num_samples=100, sampling=sampling)
            model = fit_object("box", config).model
            errors[sampling] = fidelity(model, held_out)["normal_error_deg_mean"]
    assert errors["residual"] < errors["farthest"] - 0.5
    assert errors["residual"] <= 5.0


def test_farthest_sampling_is_the_paper_sampling_and_the_default(box):
    config = gp.GPISConfig()
    assert config.sampling == "farthest" and config.num_samples == 60
    from gpis_jax.objects import sample_surface

    np.testing.assert_array_equal(training_samples(box, config).points, sample_surface(box, 60, seed=0).points)
    paper = load_config("paper").gpis
    assert (paper.sampling, paper.num_samples) == ("farthest", 60)
    fine = load_config("fine_surface").gpis
    assert (fine.sampling, fine.num_samples) == ("residual", 100)


def test_float32_residual_fit_is_finite_and_near_float64():
    """The default float32 path as users run it (fit in float64, the model cast to float32)."""
    config = gp.GPISConfig(sampling="residual")
    model64 = fit_object("teacan", config).model
    model32 = model64.astype(jnp.float32)
    assert model32.weights.dtype == np.float32
    held_out = dense_samples(load_object("teacan"), 500)
    f32, f64 = fidelity(model32, held_out), fidelity(model64, held_out)
    assert np.isfinite(f32["normal_error_deg_mean"]) and abs(f32["normal_error_deg_mean"] - f64["normal_error_deg_mean"]) < 0.2


@pytest.mark.parametrize("key, value, message", [
    ("sampling", "random", "sampling must be 'farthest' or 'residual'"),
    ("residual_start", 0.0, r"residual_start must be in \(0, 1\]"),
    ("residual_rounds", 0, "residual_rounds must be an integer >= 1"),
    ("residual_rounds", 2.5, r"residual_rounds = 2.5: expected int"),
])
def test_bad_residual_options_are_named_errors(key, value, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict({"gpis": {key: value}})


def test_inside_test_of_the_rounds_is_the_fit_one(box):
    """The rounds fit with the same inside test as the final fit (the medial interior sample)."""
    config = dataclasses.replace(gp.GPISConfig(), sampling="residual", num_samples=30, residual_rounds=2)
    inside = inside_test(box, config)
    samples = training_samples(box, config, signed_distance=inside)
    model, _ = gp.fit(samples.points, samples.normals, config, signed_distance=inside)
    assert inside(np.asarray(model.interior)[None])[0] < 0  # the interior sample is inside the box


def test_farthest_points_continue_from_a_chosen_start(box):
    """``farthest_point_subsample(start=...)`` (the residual rounds' fallback) continues the same sequence."""
    points, normals = candidate_pool(box, 40, seed=1)
    whole = farthest_point_subsample(points, 40, seed=1, normals=normals, normal_weight=0.1)
    resumed = farthest_point_subsample(points, 40, normals=normals, normal_weight=0.1, start=whole[:15])
    np.testing.assert_array_equal(resumed, whole)


def test_a_failed_round_fit_continues_the_farthest_points(box, monkeypatch):
    """A round whose fit fails (here every fit: a singular Gram) has no residual to go by: the rest of
    the samples continue the farthest-point sequence from the chosen start."""
    from gpis_jax.errors import PointCloudError

    def singular(*args, **kwargs):
        raise PointCloudError("the GPIS Gram matrix is singular")

    config = gp.GPISConfig(sampling="residual", residual_start=0.5, residual_rounds=3)
    points, normals = candidate_pool(box, 40, seed=2)
    monkeypatch.setattr(rs.gp, "fit", singular)
    samples = rs.residual_samples(points, normals, 40, config, seed=2)
    np.testing.assert_array_equal(samples.points, points[farthest_point_subsample(points, 40, seed=2)])
