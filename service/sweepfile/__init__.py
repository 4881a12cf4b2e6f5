"""The sweep file (docs/sweep-file.md), the front process's: read, validated, limited.

One module per job:

``document``
    The document model (pydantic) and its rules: ``load_spec`` and ``SweepSpec``, whose
    ``settings()`` derives the frozen ``workers.settings.Settings`` the tasks run with;
    ``read_document``, the file's JSON read within bounds.
``faults``
    ``Fault``, ``SpecError`` and ``LimitError``: every refusal, named by its place.
``limits``
    ``estimate`` and ``check_limits``: a sweep's work and memory against the configured
    limits (the ``VOI_SWEEP_MAX_*`` variables).

The template grammar is ``workers.templates``, the stored grid's size
``workers.settings.stored_points_per_dim``. Nothing in ``workers`` imports this package:
the dependency arrows point from the front process to the numerics, never back.
"""
from service.sweepfile.document import (
    MAX_CHANNEL_POINTS,
    MAX_CURVE_POINTS,
    MAX_NESTING,
    MAX_NUMBER_LENGTH,
    RESERVED_NAMES,
    ChannelSpec,
    ClosedLoopSpec,
    MonteCarloSpec,
    ParameterRange,
    SweepSpec,
    System,
    SystemSpec,
    SystemTemplate,
    ThetaRange,
    ValueIterationSpec,
    load_spec,
    read_document,
)
from service.sweepfile.faults import Fault, LimitError, SpecError
from service.sweepfile.limits import EXPANSION_CEILING, check_limits, estimate

__all__ = [
    "RESERVED_NAMES",
    "EXPANSION_CEILING",
    "Fault",
    "SpecError",
    "LimitError",
    "SystemSpec",
    "SystemTemplate",
    "ParameterRange",
    "System",
    "ThetaRange",
    "ValueIterationSpec",
    "MonteCarloSpec",
    "ClosedLoopSpec",
    "ChannelSpec",
    "SweepSpec",
    "estimate",
    "check_limits",
    "load_spec",
    "read_document",
    "MAX_CURVE_POINTS",
    "MAX_CHANNEL_POINTS",
    "MAX_NESTING",
    "MAX_NUMBER_LENGTH",
]
