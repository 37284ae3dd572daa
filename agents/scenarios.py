"""Named scenarios: the paper's setup and harder ones in which a residual has something to learn.

A scenario is a set of ``FaraAT2-v0`` options; training and evaluation select it by name.
Training also takes a mix, ``paper+payload``: the vector env's slots cycle through the
named scenarios, so an agent sees the arm with and without the payload.

| name | what changes | why it is harder for AFxTSMC |
|---|---|---|
| ``paper`` | nothing: the paper's section 4.1 | (the reference case) |
| ``payload`` | a 10 kg tool on link 3 that the nominal model does not know | the lumped disturbance grows by ~W⁻¹·(payload gravity and inertia), far above what Observer 3 (L = 20) follows on joint 3 |
| ``heavy_mismatch`` | nominal model 0.6 × the true one (mismatch 0.4) and disturbance torques ×2 | D is ~3× larger and changes faster; the observer lags more |

Measured, one 30 s episode, steady-state RMSE after 1.5 s (J1, J2, J3) [rad]: A4 on
``paper`` 4.9e-7, 2.5e-6, 8.4e-4; on ``payload`` 5.7e-7, 3.5e-6, 0.12; on
``heavy_mismatch`` 1.9e-6, 3.2e-2, 0.27 (A1 there: 1.9e-4, 4.2e-2, 0.52).
"""

from __future__ import annotations

from typing import Any

SCENARIOS: dict[str, dict[str, Any]] = {
    "paper": {},
    "payload": {"payload_mass": 10.0},
    "heavy_mismatch": {"mismatch": 0.4, "disturbance_scale": 2.0},
}


def scenario_names(spec: str) -> list[str]:
    """``"paper+payload"`` → ["paper", "payload"]: a training mix, one scenario per vector-env
    slot in turn; ``ValueError`` names an unknown one."""
    if str(spec).startswith("suite:"):  # the training distribution (agents/suites.py)
        return [str(spec)]
    names = [n.strip() for n in str(spec).split("+")]
    for n in names:
        scenario_kwargs(n)
    return names


def scenario_kwargs(name: str) -> dict[str, Any]:
    """The env options of scenario ``name``; ``ValueError`` lists the choices otherwise."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    return dict(SCENARIOS[name])
