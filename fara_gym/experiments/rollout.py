"""Run one policy on one environment and record what the metrics and figures need."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from fara_gym.env import FaraAT2Env
from fara_gym.protocols import PolicyPredictor, PolicyWithInternals
from fara_gym.spaces import OBS, OBS_DIM


def rollout(env: FaraAT2Env, policy: PolicyPredictor | PolicyWithInternals, duration_s: float,
            seed: int | None = 0, internals: tuple[str, ...] = (),
            on_step: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Roll ``policy`` (a ``PolicyPredictor``; a ``PolicyWithInternals`` if ``internals``
    are requested) for ``duration_s`` seconds.

    Returns arrays sampled at every step, index k = state at t_k = k·dt (k = 0..N):
    ``t`` (N+1,), ``q``, ``q_ref``, ``e`` (N+1, 3); per control step k = 0..N−1:
    ``u`` (applied torque), ``d`` (the exact lumped disturbance of that step) and each
    requested policy internal (``policy.internals[name]`` after the call of step k).
    ``terminated``/``reason``/``steps`` describe how the run ended.
    """
    if internals and not isinstance(policy, PolicyWithInternals):
        raise ValueError(f"internals {internals} requested but the policy "
                         f"({type(policy).__name__}) exposes no internals")
    n = int(round(duration_s / env.dt))
    obs, _ = env.reset(seed=seed)
    observed = np.empty((n + 1, OBS_DIM))  # whole rows: one copy per step, q and q_d cut after
    u = np.empty((n, 3))
    d = np.empty((n, 3))
    rec = {name: np.empty((n, 3)) for name in internals}
    observed[0] = obs
    first, later = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
    start = first
    predict, step = policy.predict, env.step
    reason, steps = "", n
    for k in range(n):
        action, _ = predict(obs[None], episode_start=start, deterministic=True)
        start = later
        for name in internals:
            rec[name][k] = policy.internals[name][0]
        obs, _, terminated, _, info = step(action[0])
        u[k], d[k] = info["applied_torque"], info["lumped_disturbance"]
        observed[k + 1] = obs
        if on_step is not None:
            on_step(k)
        if terminated:
            reason, steps = info["termination_reason"], k + 1
            break
    t = np.arange(steps + 1) * env.dt
    q = np.ascontiguousarray(observed[: steps + 1, OBS.q])
    q_ref = np.ascontiguousarray(observed[: steps + 1, OBS.q_ref])
    out = {"t": t, "q": q, "q_ref": q_ref, "e": q - q_ref, "u": u[:steps], "d": d[:steps],
           "terminated": bool(reason), "reason": reason, "steps": steps}
    out.update({name: arr[:steps] for name, arr in rec.items()})
    return out


def decimate(trace: dict[str, Any], every: int) -> dict[str, NDArray]:
    """Every ``every``-th sample of each array (for figures), plus the scalars."""
    return {k: (v[::every] if isinstance(v, np.ndarray) else np.asarray(v))
            for k, v in trace.items()}
