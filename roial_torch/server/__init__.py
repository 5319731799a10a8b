r"""``roial serve``: a stored study over HTTP, for the device's software and the operator.

- :mod:`roial_torch.server.study`: :class:`~roial_torch.server.study.StudyService`, the study
  behind the server (the session on a writer thread of its own, a read-only store for the
  records) and :func:`~roial_torch.server.study.record_answer`, the answer contract
  (recorded once; the same answer again adds nothing; a conflicting one is refused);
- :mod:`roial_torch.server.landscape`: what the live page draws, from the loop's posterior;
- :mod:`roial_torch.server.schema`: the request and response bodies (pydantic);
- :mod:`roial_torch.server.app`: the FastAPI application (routes that only translate, the
  token, the body size limit, one-line JSON errors) and the live page in ``static/``.

The command is ``roial serve STUDY.db`` (:mod:`roial_torch.cli.serve`); the torch-free client
is :mod:`roial_torch.studies.client`. Importing this package imports neither FastAPI nor torch.
"""
