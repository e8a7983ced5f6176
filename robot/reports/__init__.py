"""Reports: every paper table and figure, our own diagnostics, and the generated RESULTS.md.

Modules, lowest first: ``config`` (the ``report:`` params section), ``inputs`` (reading the
pipeline's metrics, plots and per-step trajectories, with clear errors for missing required
files), ``tables``, ``figures``, ``animation`` and ``results`` (claims of the paper checked
against the twin's numbers). The DVC stage is ``stages/report.py``.
"""
