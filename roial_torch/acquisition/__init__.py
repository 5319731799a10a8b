"""Acquisition functions for ROIAL: the region of interest, information gain and baselines."""

from roial_torch.acquisition.baselines import RandomSelection, ROIUncertaintySampling
from roial_torch.acquisition.information import ordinal_information, ordinal_preference_information
from roial_torch.acquisition.information_gain import ROIInformationGain
from roial_torch.acquisition.region_of_interest import ROIAcquisitionFunction, region_of_interest

__all__ = [
    "ROIAcquisitionFunction",
    "ROIInformationGain",
    "ROIUncertaintySampling",
    "RandomSelection",
    "ordinal_information",
    "ordinal_preference_information",
    "region_of_interest",
]
