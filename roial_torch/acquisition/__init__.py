"""Acquisition functions for ROIAL: the region of interest, information gain and baselines.

To write your own, subclass :class:`ROIAcquisitionFunction` (its docstring has a complete
ROI-restricted upper confidence bound) or use any BoTorch acquisition; the loop, study files
and ``roial simulate`` accept it by class, factory or ``"module:attr"``
(:mod:`roial_torch.acquisition.factory`).
"""

from roial_torch.acquisition.baselines import RandomSelection, ROIUncertaintySampling
from roial_torch.acquisition.information import ordinal_information, ordinal_preference_information
from roial_torch.acquisition.information_gain import ROIInformationGain
from roial_torch.acquisition.factory import (
    AcquisitionContext,
    AcquisitionFactory,
    AcquisitionSpec,
    resolve_acquisition,
)
from roial_torch.acquisition.variance import (
    ROIExpectedLabelErrorReduction,
    ROIIntegratedVarianceReduction,
    posterior_cross_covariance,
)
from roial_torch.acquisition.region_of_interest import (
    ROIAcquisitionFunction,
    check_candidates,
    region_of_interest,
    roi_batch_mode,
    roi_margin,
)

__all__ = [
    "AcquisitionContext",
    "AcquisitionFactory",
    "AcquisitionSpec",
    "ROIAcquisitionFunction",
    "ROIExpectedLabelErrorReduction",
    "ROIIntegratedVarianceReduction",
    "ROIInformationGain",
    "ROIUncertaintySampling",
    "RandomSelection",
    "check_candidates",
    "ordinal_information",
    "ordinal_preference_information",
    "posterior_cross_covariance",
    "region_of_interest",
    "resolve_acquisition",
    "roi_batch_mode",
    "roi_margin",
]
