"""Acquisition functions for ROIAL: the region of interest, information gain and baselines.

To write your own, subclass :class:`ROIAcquisitionFunction` (its docstring has a complete
upper confidence bound) or use any BoTorch acquisition; the loop, study files and
``roial simulate`` accept it by class, factory or ``"module:attr"``
(:mod:`roial_torch.acquisition.factory`). The region of interest is one value,
:class:`RegionOfInterest`, that the optimisers apply (:mod:`roial_torch.optim`); for BoTorch's
optimisers, :class:`ROIRestrictedAcquisitionFunction` (discrete candidates) and
:class:`ROIPenalizedAcquisitionFunction` (``optimize_acqf`` on a box) wrap any acquisition.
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
    ROIPenalizedAcquisitionFunction,
    ROIPenalty,
    ROIRestrictedAcquisitionFunction,
    RegionOfInterest,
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
    "ROIPenalizedAcquisitionFunction",
    "ROIPenalty",
    "ROIRestrictedAcquisitionFunction",
    "ROIUncertaintySampling",
    "RandomSelection",
    "RegionOfInterest",
    "check_candidates",
    "ordinal_information",
    "ordinal_preference_information",
    "posterior_cross_covariance",
    "region_of_interest",
    "resolve_acquisition",
    "roi_batch_mode",
    "roi_margin",
]
