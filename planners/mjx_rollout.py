"""Batched open-loop rollouts of a validation scene in MuJoCo MJX: the ``"mjx"`` back end of
:class:`planners.physics.Simulator` (issue 10, "Speed").

The same contract as the other back ends: full physics states (B, nstate) in MuJoCo's
``mjSTATE_FULLPHYSICS`` layout and per-step controls (B, T, ncontrol) in the ``CONTROL_SPEC``
layout (servo targets, mocap palm pose, external force on the object) in, the final states out.
One rollout is a ``lax.scan`` of ``mjx.step`` over its T steps from a fresh ``mjx.Data`` (the
solver's warm start at zero, as the C back ends start every call); rollouts are ``vmap``-ed and the
whole batch is one jitted program on JAX's default device (the GPU where there is one).

Compiles: one per (model variant, padded batch, T), each tens of seconds. A batch is padded (by
repeating its first rollout) to the smallest batch size already compiled for its model variant and
T that holds it, else to a power of two (at least ``MIN_BUCKET``): the protocol's batches only
shrink as rollouts finish or drop, so they reuse the first, largest program instead of compiling
one per size; it runs in chunks of ``check_s`` (a few distinct T). A validation of one scene thus
compiles a handful of programs.

Precision and agreement: MJX computes in JAX's default dtype (float32 unless ``jax_enable_x64``)
and its convex collision routines are not MuJoCo C's, so trajectories agree with the C back ends
only approximately and outcomes can differ for grasps at the edge of holding; a state that turns
non-finite is reported as such (the protocol calls it ``unstable``). MuJoCo C resets a simulation
whose accelerations blow up; MJX does not, so there the non-finite check is what catches it.
Host-side conversion only at the edges (numpy in, numpy out).
"""

from __future__ import annotations

import mujoco
import numpy as np

from gpis_jax.errors import OptionError

MIN_BUCKET = 8


def _bucket(batch: int, compiled=()) -> int:
    """Padded size of a batch of ``batch`` rollouts: the smallest of ``compiled`` that holds it, else
    the next power of two (at least MIN_BUCKET)."""
    fits = [size for size in compiled if size >= batch]
    return min(fits) if fits else max(MIN_BUCKET, 1 << (int(batch) - 1).bit_length())


class MjxRollouts:
    """MJX copies of a scene's two models (gravity off / on) and the jitted batched rollout.

    ``model``, ``model_gravity``: the scene's ``MjModel`` pair (same sizes); ``state_offsets``,
    ``control_offsets``: {mjtState bit: (start, size)} of the state and control vectors."""

    def __init__(self, model: mujoco.MjModel, model_gravity: mujoco.MjModel, state_offsets: dict, control_offsets: dict):
        import jax
        from mujoco import mjx

        unsupported = [name for name in ("mjSTATE_HISTORY", "mjSTATE_PLUGIN", "mjSTATE_PLASTIC")
                       if state_offsets.get(int(getattr(mujoco.mjtState, name)), (0, 0))[1]]
        if unsupported:
            raise OptionError(f"backend 'mjx': the scene has state this back end does not carry ({', '.join(unsupported)}); "
                              "use backend = 'rollout'")
        self._jax, self._mjx = jax, mjx
        self._models = (mjx.put_model(model), mjx.put_model(model_gravity))
        self._nstate = sum(size for _, size in state_offsets.values())
        self._state, self._control = dict(state_offsets), dict(control_offsets)
        self._sizes = {"nbody": model.nbody, "nmocap": model.nmocap}
        self._run = jax.jit(jax.vmap(self._rollout, in_axes=(None, 0, 0)))
        self._compiled: dict[tuple, set] = {}  # (gravity, T) -> padded batch sizes run so far

    def _rollout(self, mx, state, controls):
        """One rollout: state (nstate,), controls (T, ncontrol) -> final state (nstate,)."""
        jnp, mjx = self._jax.numpy, self._mjx
        S, C = mujoco.mjtState, self._control

        def part(vector, offsets, bit):
            start, size = offsets[int(bit)]
            return vector[start:start + size]

        data = mjx.make_data(mx)
        data = data.replace(time=part(state, self._state, S.mjSTATE_TIME)[0],
                            qpos=part(state, self._state, S.mjSTATE_QPOS),
                            qvel=part(state, self._state, S.mjSTATE_QVEL),
                            act=part(state, self._state, S.mjSTATE_ACT))

        def step(d, control):
            d = d.replace(ctrl=part(control, C, S.mjSTATE_CTRL),
                          xfrc_applied=part(control, C, S.mjSTATE_XFRC_APPLIED).reshape(self._sizes["nbody"], 6),
                          mocap_pos=part(control, C, S.mjSTATE_MOCAP_POS).reshape(self._sizes["nmocap"], 3),
                          mocap_quat=part(control, C, S.mjSTATE_MOCAP_QUAT).reshape(self._sizes["nmocap"], 4))
            return mjx.step(mx, d), None

        data, _ = self._jax.lax.scan(step, data, controls)
        final = jnp.zeros(self._nstate, dtype=data.qpos.dtype)
        for bit, value in ((S.mjSTATE_TIME, data.time[None]), (S.mjSTATE_QPOS, data.qpos),
                           (S.mjSTATE_QVEL, data.qvel), (S.mjSTATE_ACT, data.act)):
            start, size = self._state[int(bit)]
            if size:
                final = final.at[start:start + size].set(value.astype(final.dtype))
        return final

    def run(self, gravity, states, controls) -> np.ndarray:
        """Final states (B, nstate) after ``controls`` (B, T, ncontrol) from ``states`` (B, nstate);
        ``gravity`` (B,) bool picks the gravity-on model for a rollout. Host numpy in and out."""
        gravity = np.asarray(gravity, bool)
        final = np.empty_like(np.asarray(states, float))
        for flag in (False, True):
            rows = np.flatnonzero(gravity == flag)
            if rows.size == 0:
                continue
            sizes = self._compiled.setdefault((flag, np.shape(controls)[1]), set())
            size = _bucket(rows.size, sizes)
            sizes.add(size)
            padded = np.concatenate([rows, np.full(size - rows.size, rows[0])])
            with self._jax.default_matmul_precision("highest"):  # no TF32 on GPUs: MuJoCo C computes in float64
                out = self._run(self._models[int(flag)], np.asarray(states)[padded], np.asarray(controls)[padded])
            final[rows] = np.asarray(out, float)[:rows.size]
        return final
