"""The sweep file (docs/sweep-file.md), the front process's: read, validated, limited.

One module per job, each importing only the ones above it in this list:

``faults``
    ``Fault``, ``SpecError`` and ``LimitError``: every refusal, named by its place (and
    pydantic's errors turned into them).
``reading``
    ``read_document``, the file's JSON read within bounds.
``fields``
    The field types and their validators: matrices, labels, loss, the ranges and lists
    of theta, rate and a template's parameters.
``templates``
    ``SystemTemplate``, a system over named plant parameters, and ``RESERVED_NAMES``.
``limits``
    ``estimate`` and ``check_limits``: a sweep's work and memory against the configured
    limits (the ``VOI_SWEEP_MAX_*`` variables).
``document``
    The document model (pydantic): ``load_spec`` and ``SweepSpec``, whose ``settings()``
    derives the frozen ``workers.settings.Settings`` the tasks run with.

The template grammar is ``workers.templates``, the stored grid's size
``workers.settings.stored_points_per_dim``. Nothing in ``workers`` imports this package:
the dependency arrows point from the front process to the numerics, never back.
"""
from service.sweepfile.document import (
    MAX_CHANNEL_POINTS,
    MAX_CURVE_POINTS,
    ChannelSpec,
    ClosedLoopSpec,
    MonteCarloSpec,
    SweepSpec,
    System,
    SystemSpec,
    ValueIterationSpec,
    load_spec,
)
from service.sweepfile.faults import Fault, LimitError, SpecError
from service.sweepfile.fields import ParameterRange, Range, ThetaRange
from service.sweepfile.limits import EXPANSION_CEILING, check_limits, estimate
from service.sweepfile.reading import MAX_NESTING, MAX_NUMBER_LENGTH, read_document
from service.sweepfile.templates import RESERVED_NAMES, SystemTemplate

__all__ = [
    "RESERVED_NAMES",
    "EXPANSION_CEILING",
    "Fault",
    "SpecError",
    "LimitError",
    "SystemSpec",
    "SystemTemplate",
    "Range",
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
