"""headfit.adapt — scan ingestion, global and local adaptation, texture, outputs, batch and CLI.

The pipeline's stages live one concept per module; :mod:`adapt.pipeline` orchestrates them.
Heavy modules are imported lazily so that ``headfit --help`` stays fast.
"""

from headfit import __version__  # noqa: F401  (one version, on the ground floor)
