"""The Laplace marginal log likelihood and hyperparameter fitting."""

from roial_torch.mlls.diagnostics import HyperparameterWarning
from roial_torch.mlls.fitting import fit_hyperparameters, hyperparameter_parameters, hyperparameter_values
from roial_torch.mlls.hyperparameter_posterior import HyperparameterSamples, sample_hyperparameters, sample_model_average
from roial_torch.mlls.laplace_mll import LaplaceMarginalLogLikelihood
from roial_torch.mlls.noise import NoiseReport, label_flip_probability, noise_quantities, noise_report

__all__ = [
    "HyperparameterSamples", "HyperparameterWarning", "LaplaceMarginalLogLikelihood", "NoiseReport",
    "fit_hyperparameters", "hyperparameter_parameters", "hyperparameter_values", "label_flip_probability",
    "noise_quantities", "noise_report", "sample_hyperparameters", "sample_model_average",
]
