"""The paper's observers and controllers as policies with the Stable-Baselines3 interface.

Imports only numpy and ``fara_gym``'s core (the model; ``fara_gym.validation`` for the
configurations' checks), never PyBullet, torch or SB3::

    from controllers import AFxTSMC
    policy = AFxTSMC.from_env(env)
    action, _ = policy.predict(obs, episode_start=episode_start)

The laws (observers, A4's law and adaptation) are pure functions in ``controllers.laws``;
every controller is a ``ControllerPolicy`` (an ABC with final public methods) and
satisfies ``fara_gym.protocols.PolicyWithInternals``. A slot starts a new episode when
``episode_start`` marks it or when its observation's time goes back to the start.
"""

from controllers.afxtsmc import AFxTSMC, AFxTSMCConfig
from controllers.atdc import ATDC, ATDCConfig
from controllers.base import ControllerPolicy, StepModel
from controllers.computed_torque import ComputedTorque, ComputedTorqueConfig
from controllers.ftsmc import FTSMC, FTSMCConfig
from controllers.ntsmc import NTSMC, NTSMCConfig
from controllers.observers import FxTDO, FxTDOGains, TOSMO, TOSMOGains, make_observer
from controllers.smc import ConventionalSMC, SMCConfig

# The paper's method labels (Example 2) and the simplest baseline.
METHODS = {"A1": FTSMC, "A2": NTSMC, "A3": ATDC, "A4": AFxTSMC, "CT": ComputedTorque}

__all__ = ["AFxTSMC", "AFxTSMCConfig", "ATDC", "ATDCConfig", "ControllerPolicy", "StepModel",
           "ComputedTorque", "ComputedTorqueConfig", "FTSMC", "FTSMCConfig", "NTSMC",
           "NTSMCConfig", "FxTDO", "FxTDOGains", "TOSMO", "TOSMOGains", "make_observer",
           "ConventionalSMC", "SMCConfig", "METHODS"]
