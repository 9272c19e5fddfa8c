"""headfit.adapt — scan ingestion, global and local adaptation, texture, outputs, batch and CLI.

The pipeline's stages live one concept per module; :mod:`adapt.pipeline` orchestrates them.
Heavy modules are imported lazily so that ``headfit --help`` stays fast.
"""

__version__ = "0.1.0"
