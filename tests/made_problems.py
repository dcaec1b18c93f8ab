"""Small planning problems shared by test modules (imported like ``made_results``)."""


def dora_sphere(grid_side: int = 4):
    """The Dora hand on the 60-sample sphere GPIS, float64: ``(problem, palm grid of grid_side^2 poses)``."""
    import jax.numpy as jnp
    import numpy as np

    from gpis_jax import gpis as gp
    from gpis_jax.objects import load_object, sample_surface
    from hands.kinematics import load_hand
    from planners import planner as pl
    from planners.config import GridConfig
    from planners.grid import palm_grid

    hand = load_hand("dora")
    samples = sample_surface(load_object("sphere"), count=60, seed=0)
    model, _ = gp.fit(samples.points, samples.normals)
    problem = pl.make_problem(hand, model, samples.points, jnp.float64)
    grid = palm_grid(hand, samples.points, np.asarray(problem.gpis.centre),
                     GridConfig(num_azimuth=grid_side, num_polar=grid_side))
    return problem, grid
