"""The batch-first core of the environment: N arms in one PyBullet world, one step for all.

``ArmBatch`` holds every per-arm quantity as an array with a leading arm axis and does,
for all N arms in one pass, the action check, friction, disturbance torques, the exact
lumped disturbance D, the divergence checks, rewards and observations: one compiled call
before PyBullet's step and one after (``fara_gym.kernels.pre_step_kernel`` /
``post_step_kernel``), or the same laws called once on the whole batch by numpy
(``pre_step_numpy``/``post_step_numpy`` below; ``FARA_GYM_BACKEND=numpy``, or numba not
installed). PyBullet's per-body calls are the only per-arm Python work left.

Both ``FaraAT2Env`` (a batch of one) and ``FaraAT2VectorEnv`` (a batch of N) step through
this class, so arm i of a batch follows exactly the trajectory of a single env with the
same seed and options (tested bit for bit).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from fara_gym import kernels
from fara_gym.config import EnvConfig
from fara_gym.disturbances import COULOMB, VISCOUS
from fara_gym.kernels import INFO, NON_FINITE, OK, PARAM, TOO_FAST
from fara_gym.plants import file_arm
from fara_gym.references import ReferenceTable, random_reference
from fara_gym.sim import BulletWorld
from fara_gym.spaces import OBS, OBS_DIM

TABLE_CHUNK = 1000  # steps of reference tabulated at a time, per arm
# The env's info fields: (name, slice of a row of the core's info array) for the (3,)
# arrays and (name, column) for the scalars, from the one layout ``kernels.INFO``.
INFO_ARRAYS = tuple((name, INFO.slice(name)) for name, width in INFO.fields
                    if width == 3)
INFO_SCALARS = tuple((name, getattr(INFO, name)) for name in
                     ("time", "reward_tracking", "reward_velocity", "reward_torque_rate"))
# (name, index of the field's view in the (n, INFO.size) info array), in that order.
_INFO_VIEWS = tuple((name, (slice(None), at)) for name, at in INFO_ARRAYS + INFO_SCALARS)


def arm_parameters(arm: EnvConfig) -> NDArray:
    """One arm's row of the kernels' parameter array (PARAM.size,)."""
    p = np.zeros(PARAM.size)
    p[PARAM.slice("torque_limit")] = arm.torque_limit
    p[PARAM.disturbance_scale] = arm.disturbance_scale
    p[PARAM.disturbance_on] = float(arm.disturbance)
    p[PARAM.friction_on] = float(arm.friction)
    same = arm.nominal_model.params is arm.model.params
    p[PARAM.same_model] = float(same)
    p[PARAM.scale_ratio] = arm.nominal_model.scale / arm.model.scale
    p[PARAM.true_scale] = arm.model.scale
    p[PARAM.nominal_scale] = arm.nominal_model.scale
    p[PARAM.w_pos], p[PARAM.w_vel], p[PARAM.w_rate] = arm.w_pos, arm.w_vel, arm.w_rate
    p[PARAM.max_velocity], p[PARAM.max_position] = arm.max_velocity, arm.max_position
    p[PARAM.episode_length_s] = np.inf if arm.episode_length_s is None else arm.episode_length_s
    p[PARAM.slice("disturbance_amplitude")] = arm.plant.disturbance_amplitudes().ravel()
    return p


def _custom_arm(arm: EnvConfig) -> bool:
    """True unless the arm is the packaged URDF's (no payload, the file's CoMs)."""
    return arm.payload_mass > 0 or not np.array_equal(arm.model.params.com, file_arm().com)


def arm_coefficients(arm: EnvConfig) -> NDArray:
    """One arm's basis coefficients for the kernels (13, COEF.size)."""
    cw, cg = arm.model.basis_coefficients
    cw_n, cg_n = arm.nominal_model.basis_coefficients
    return np.concatenate((cw, cg, cw_n, cg_n), axis=1)


# ---------------------------------------------------------------------- numpy path
# The kernels' laws called once on the whole batch: the (n, k) arrays are passed
# transposed, so a law's ``x[j]`` is the column of field j.
def pre_step_numpy(action, k, p, coef, state, dt, coulomb, viscous,
                   tau_apply, info, clipped) -> int:
    """``kernels.pre_step_kernel`` on numpy (same arguments and outputs)."""
    finite = np.isfinite(action).all(axis=1)
    if not finite.all():
        return int(np.argmin(finite))
    pt = p.T
    td = kernels.disturbance_torque(kernels.disturbance_terms(k * dt),
                                    pt[PARAM.slice("disturbance_amplitude")], pt[PARAM.disturbance_scale])
    (clipped[:], info[:, INFO.slice("applied_torque")], info[:, INFO.slice("disturbance_torque")],
     info[:, INFO.slice("friction_torque")], tau_apply[:]) = kernels.joint_torques(
        action, p[:, PARAM.slice("torque_limit")], np.stack(td, axis=-1),
        p[:, PARAM.disturbance_on, None] != 0.0, p[:, PARAM.friction_on, None] != 0.0,
        state[:, 3:6], coulomb, viscous)
    resist = info[:, INFO.slice("friction_torque")] + info[:, INFO.slice("disturbance_torque")]
    with np.errstate(all="ignore"):  # as silent as the compiled solve
        d = kernels.lumped_disturbance(state.T[0:3], state.T[3:6],
                                       info.T[INFO.slice("applied_torque")], resist.T, pt,
                                       coef.transpose(1, 2, 0))
    info[:, INFO.slice("lumped_disturbance")] = np.transpose(d)
    return -1


def post_step_numpy(new, state, k, ref, ref_start, p, prev_tau, obs, info, code,
                    truncated, dt) -> None:
    """``kernels.post_step_kernel`` on numpy (same arguments and outputs)."""
    k += 1
    ref_rows = ref[np.arange(len(k)), k - ref_start].T
    with np.errstate(invalid="ignore"):  # comparisons of a non-finite state's NaN maxima
        code[:], truncated[:] = kernels.post_step_arm(new.T, ref_rows, k, p.T, dt, state.T,
                                                      prev_tau.T, obs.T, info.T)


# ---------------------------------------------------------------------- the core
class ArmBatch:
    """N arms, each with its own validated options, in one PyBullet world.

    Args:
        arms: one ``fara_gym.config.EnvConfig`` per arm.
        dt: physics step [s].
        gui: open PyBullet's window (single env with ``render_mode="human"``).

    Every array has the arm axis first: ``obs`` (n, 19), ``info`` (n, INFO.size) (columns
    named by ``fara_gym.kernels.INFO``), ``clipped`` (n, 3), ``code`` (n,) (divergence
    reason, ``kernels.OK`` … ``TOO_FAR``), ``truncated`` (n,) (by ``episode_length_s``),
    ``k`` (n,) steps since each arm's reset. They are the core's own buffers: callers copy.
    """

    def __init__(self, arms: Sequence[EnvConfig], dt: float, gui: bool = False) -> None:
        self.arms = list(arms)
        self.n = n = len(self.arms)
        self.dt = float(dt)
        self.numba = kernels.backend() == "numba"
        self._pre = kernels.pre_step_kernel if self.numba else pre_step_numpy
        self._post = kernels.post_step_kernel if self.numba else post_step_numpy
        self.params = np.stack([arm_parameters(a) for a in self.arms])
        self.coef = np.stack([arm_coefficients(a) for a in self.arms])
        self.state = np.zeros((n, 6))
        self.new = np.zeros((n, 6))
        self.k = np.zeros(n, dtype=np.int64)
        self.prev_tau = np.zeros((n, 3))
        self.obs = np.zeros((n, OBS_DIM))
        self.info = np.zeros((n, INFO.size))
        self.clipped = np.zeros((n, 3), dtype=np.bool_)
        self.code = np.zeros(n, dtype=np.int64)
        self.truncated = np.zeros(n, dtype=np.bool_)
        self.tau_apply = np.zeros((n, 3))
        self.ref = np.zeros((n, TABLE_CHUNK, 9))
        self.ref_start = np.zeros(n, dtype=np.int64)
        self.references = [a.plant.reference() for a in self.arms]
        self._tables: list[ReferenceTable | None] = [None] * n
        self._margin = 0  # steps every arm can take before a reference refill is due
        # The packaged URDF holds the default reading; any other arm is loaded rewritten.
        self.sim = BulletWorld(self.dt, [a.model.params if _custom_arm(a) else None
                                         for a in self.arms], gui=gui)
        # The kernels' arguments after the action: the core's own buffers, bound once.
        self._pre_args = (self.k, self.params, self.coef, self.state, self.dt, COULOMB, VISCOUS,
                          self.tau_apply, self.info, self.clipped)
        self._post_args = (self.new, self.state, self.k, self.ref, self.ref_start, self.params,
                           self.prev_tau, self.obs, self.info, self.code, self.truncated, self.dt)

    # ------------------------------------------------------------------ per arm
    def reset_arm(self, i: int, rng: np.random.Generator, q0: NDArray | None = None) -> NDArray:
        """Start arm ``i``'s episode, drawing from ``rng`` exactly what a single env draws
        from its ``np_random`` (the random reference, then the initial noise), from ``q0``
        (3,) [rad] if given (validated by the caller) or the arm's ``initial_position``;
        returns its observation row (a view)."""
        arm = self.arms[i]
        if arm.reference_kind == "random":
            self.references[i] = random_reference(rng)
        self._tables[i] = ReferenceTable(self.references[i], self.dt,
                                         arm.reference_derivatives, chunk=TABLE_CHUNK)
        q0 = (arm.initial_position if q0 is None else np.asarray(q0, dtype=np.float64)).copy()
        if arm.initial_position_noise > 0:
            q0 += rng.uniform(-arm.initial_position_noise, arm.initial_position_noise, size=3)
        self.state[i, :3], self.state[i, 3:] = q0, 0.0
        self.sim.reset(i, q0, np.zeros(3))
        self.k[i] = 0
        self.prev_tau[i] = 0.0
        self._refill(i, 0)
        self._margin = min(self._margin, TABLE_CHUNK - 1)
        o = self.obs[i]
        o[OBS.q], o[OBS.qd] = q0, 0.0
        o[OBS.q_ref.start:OBS.qdd_ref.stop] = self.ref[i, 0]
        o[OBS.torque], o[OBS.time] = 0.0, 0.0
        self.code[i], self.truncated[i] = OK, False
        return o

    def set_arm(self, i: int, arm: EnvConfig) -> None:
        """Make arm ``i`` the arm of options ``arm`` from its next ``reset_arm`` on (a new
        plant, nominal model, disturbance scale or reference per episode): its rows of
        the kernels' parameters and coefficients, its reference and, if the plant's
        inertia differs, its PyBullet body (reloaded). The rows are written in place:
        the kernels' bound buffers stay the same arrays."""
        self.arms[i] = arm
        self.params[i] = arm_parameters(arm)
        self.coef[i] = arm_coefficients(arm)
        self.references[i] = arm.plant.reference()
        self._tables[i] = None
        self.sim.replace_arm(i, arm.model.params if _custom_arm(arm) else None)

    def arm_state(self, i: int) -> dict[str, Any]:
        """Arm ``i``'s episode state (copies): what ``restore_arm`` puts back."""
        return {"reference": self.references[i], "k": int(self.k[i]),
                "state": self.state[i].copy(), "prev_tau": self.prev_tau[i].copy(),
                "obs": self.obs[i].copy()}

    def restore_arm(self, i: int, saved: dict[str, Any]) -> None:
        """Put arm ``i`` back into the episode state ``saved`` (from ``arm_state``): the
        simulator, the reference table from that step on, the observation."""
        arm = self.arms[i]
        self.references[i] = saved["reference"]
        self._tables[i] = ReferenceTable(saved["reference"], self.dt, arm.reference_derivatives,
                                         chunk=TABLE_CHUNK)
        self.k[i] = saved["k"]
        self.state[i] = saved["state"]
        self.prev_tau[i] = saved["prev_tau"]
        self.obs[i] = saved["obs"]
        self.sim.reset(i, self.state[i, :3], self.state[i, 3:])
        self._refill(i, int(self.k[i]))
        self._margin = 0  # recomputed at the next step

    def _refill(self, i: int, k0: int) -> None:
        self.ref[i] = self._tables[i].block(k0)
        self.ref_start[i] = k0

    def reason(self, i: int) -> str:
        """The termination message of arm ``i``'s last step ("" if it did not diverge)."""
        code = self.code.item(i)
        if code == OK:
            return ""
        if code == NON_FINITE:
            return "non-finite state"
        arm = self.arms[i]
        if code == TOO_FAST:
            vmax = self.info[i, INFO.max_abs_velocity]
            return f"joint velocity {vmax:.3g} rad/s exceeds max_velocity={arm.max_velocity}"
        pmax = self.info[i, INFO.max_abs_position]
        return f"joint position {pmax:.3g} rad exceeds max_position={arm.max_position:.4g}"

    # ------------------------------------------------------------------ all arms
    def step(self, action: NDArray) -> int:
        """Step every arm with ``action`` (n, 3) float64 C-contiguous, finite not yet
        checked. Returns -1, or the index of the first arm whose action is not finite —
        then nothing has changed (not the simulator, not a buffer the caller reads)."""
        bad = self._pre(action, *self._pre_args)
        if bad >= 0:
            return bad
        self.sim.step(self.tau_apply, self.new)
        if self._margin < 1:  # some arm's next observation is past its tabulated chunk
            for i in np.flatnonzero(self.k + 1 >= self.ref_start + TABLE_CHUNK):
                self._refill(i, int(self.k[i]) + 1)  # once per 1000 steps per arm
            self._margin = int(np.min(self.ref_start + TABLE_CHUNK - self.k)) - 1
        self._margin -= 1
        self._post(*self._post_args)
        return -1

    def render(self) -> NDArray:
        return self.sim.render()

    def close(self) -> None:
        self.sim.close()

    def info_dict(self) -> dict[str, NDArray]:
        """The step's info fields of every arm, named as in the env's ``info``: views of
        one fresh copy of the core's info array (so nothing the caller keeps changes)."""
        info = self.info.copy()
        out = {name: info[at] for name, at in _INFO_VIEWS}  # the index tuples built once
        out["action_clipped"] = self.clipped.copy()
        return out
