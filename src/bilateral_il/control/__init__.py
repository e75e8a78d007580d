"""Controllers of the paper's Sec. II in plain numpy (never imports the simulator)."""

from bilateral_il.control.bilateral import (
    BilateralStep,
    CommandFollower,
    ForceController,
    FourChannelBilateral,
    JointEstimator,
    PositionController,
    SlaveStep,
)
from bilateral_il.control.config import ControllerConfig, ModelMismatch
from bilateral_il.control.filters import LowPass, PseudoDerivative
from bilateral_il.control.link import DelayLine, LinkConfig
from bilateral_il.control.observers import DisturbanceObserver, NominalModel, ReactionForceObserver

__all__ = [
    "BilateralStep", "CommandFollower", "ControllerConfig", "DelayLine", "DisturbanceObserver",
    "ForceController", "FourChannelBilateral", "JointEstimator", "LinkConfig", "LowPass", "ModelMismatch",
    "NominalModel", "PositionController", "PseudoDerivative", "ReactionForceObserver", "SlaveStep",
]  # fmt: skip
