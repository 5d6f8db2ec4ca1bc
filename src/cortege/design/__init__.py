"""LMI designs, one module per family of theorems; each returns a self-verifying certificate."""

from .tracking import (
    TrackingCertificate,
    TrackingSpec,
    certify_gain,
    design_tracking,
    gain_from_pair,
    max_certified_alpha,
    max_feasible_alpha,
    spectral_alpha,
    verify_tracking,
)
from .verification import InequalityCheck, Verification

__all__ = [
    "InequalityCheck",
    "TrackingCertificate",
    "TrackingSpec",
    "Verification",
    "certify_gain",
    "design_tracking",
    "gain_from_pair",
    "max_certified_alpha",
    "max_feasible_alpha",
    "spectral_alpha",
    "verify_tracking",
]
