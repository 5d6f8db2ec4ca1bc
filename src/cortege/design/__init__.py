"""LMI designs, one module per family of theorems; each returns a self-verifying certificate.

Theorem 2.1/2.2 → :mod:`.tracking`, 2.3/Remark 2.1 → :mod:`.noise`, Chapter 3 → :mod:`.platoon`,
4.1 → :mod:`.delay`, string-stable followers (issue 12) → :mod:`.string`; every certificate derives from :class:`.certificate.Certificate`.
"""

from .certificate import Certificate
from .delay import (
    DelayCertificate,
    DelaySpec,
    check_given,
    design_delay,
    lmi_matrix,
    max_delay_bound,
    radius,
    verify_delay,
)
from .noise import (
    BSearch,
    NoiseCertificate,
    NoiseSpec,
    certify_noise_gain,
    design_noise,
    min_feasible_b,
    search_b,
    steady_offset,
    verify_noise,
)
from .platoon import ChainLink, PlatoonDesign, design_platoon
from .string import (
    FollowerLoop,
    StringDesignCertificate,
    certify_string_gain,
    design_string,
    follower_loop,
    verify_string,
)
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
    # every theorem's certificate
    "Certificate",
    "InequalityCheck",
    "Verification",
    # Theorems 2.1 and 2.2
    "TrackingCertificate",
    "TrackingSpec",
    "certify_gain",
    "design_tracking",
    "gain_from_pair",
    "max_certified_alpha",
    "max_feasible_alpha",
    "spectral_alpha",
    "verify_tracking",
    # Theorem 2.3 and Remark 2.1
    "BSearch",
    "NoiseCertificate",
    "NoiseSpec",
    "certify_noise_gain",
    "design_noise",
    "min_feasible_b",
    "search_b",
    "steady_offset",
    "verify_noise",
    # Chapter 3
    "ChainLink",
    "PlatoonDesign",
    "design_platoon",
    # Theorem 4.1
    "DelayCertificate",
    "DelaySpec",
    "check_given",
    "design_delay",
    "lmi_matrix",
    "max_delay_bound",
    "radius",
    "verify_delay",
    # string-stable followers (issue 12)
    "FollowerLoop",
    "StringDesignCertificate",
    "certify_string_gain",
    "design_string",
    "follower_loop",
    "verify_string",
]
