"""Acquisitions defined as a research user would, for the extension tests.

Imported by ``tests/acquisition/test_extension.py`` and, by name, by a study file and by
``roial simulate --acquisition tests.extension_acquisitions:ROIUpperConfidenceBound``.
"""

from roial_torch.acquisition import ROIAcquisitionFunction, roi_batch_mode


class ROIUpperConfidenceBound(ROIAcquisitionFunction):
    """Upper confidence bound ``mu + sqrt(beta) sigma`` (the loop restricts it to the region of interest)."""

    def __init__(self, model, *, beta: float = 4.0):
        super().__init__(model)
        self.beta = beta

    @roi_batch_mode
    def forward(self, X):
        mean, variance = self.model.predict(X[..., 0, :])
        return mean + self.beta**0.5 * variance.clamp_min(0).sqrt()
