"""Scan registration: every ICP variant behind :func:`register`, returning one :class:`Registration`."""

from icpslam.registration.adaptive import AdaptiveThreshold
from icpslam.registration.base import SourceSupport
from icpslam.registration.config import RegistrationConfig
from icpslam.registration.icp import METHODS, TargetCache, register
from icpslam.registration.result import Registration, Status

__all__ = [
    "METHODS",
    "AdaptiveThreshold",
    "Registration",
    "RegistrationConfig",
    "SourceSupport",
    "Status",
    "TargetCache",
    "register",
]
