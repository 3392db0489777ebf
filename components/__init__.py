"""Typed blocks: the framework (:mod:`.base`) and the library of vehicles,
controllers, channels and sources.  Importing this package registers every
library block under its class name for topology files."""
from __future__ import annotations

from .base import Block, Parameter, Port, State, REGISTRY, REQUIRED, block_type, describe_port, register
from .vehicles import LagVehicle, PointMass
from .controllers import DiscreteStateSpace, TransferFunction, Gain, Sum, SpacingError, tf_realization
from .channels import BernoulliChannel, DelayChannel, GilbertElliottChannel, SampleHold
from .mjls_controller import Demux, MJLSController, Mux
from .sources import Constant, LeadAcceleration, PiecewiseLinear, Ramp, Step, Trapezoid
from .uav import MeshSpacingError, ReferenceFilter, ShimController, YamahaR50
from .uav_nonlinear import YamahaR50Nonlinear
from .mimo import CoupledVehicle, DiagonalTransferFunction, TransferFunctionMatrix, tfm_realization
from .context import BatchCompiled, ParameterContext
from .values import FrozenParams

__all__ = ["Block", "Parameter", "Port", "State", "REGISTRY", "REQUIRED", "block_type", "describe_port",
           "register", "LagVehicle", "PointMass", "TransferFunction", "Gain", "Sum", "SpacingError",
           "tf_realization", "DiscreteStateSpace", "BernoulliChannel", "DelayChannel", "GilbertElliottChannel", "SampleHold", "MJLSController", "Mux", "Demux", "Constant", "LeadAcceleration", "PiecewiseLinear", "Ramp", "Step", "Trapezoid",
           "MeshSpacingError", "ReferenceFilter", "ShimController", "YamahaR50", "YamahaR50Nonlinear",
           "CoupledVehicle", "DiagonalTransferFunction", "TransferFunctionMatrix", "tfm_realization",
           "BatchCompiled", "ParameterContext", "FrozenParams"]
