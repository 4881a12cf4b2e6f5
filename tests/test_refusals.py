"""Sweep files refused by their validation at one field, with its reason, in this
process (the same files go through the three routes of a real server in
test_bad_input.py, and through ``voi-sweep run`` in test_cli_arguments.py)."""
from __future__ import annotations

import pytest

from bad_bodies import BAD_FIELDS
from service.sweepfile import SpecError, load_spec, read_document


@pytest.mark.parametrize("bad", BAD_FIELDS, ids=[bad.name for bad in BAD_FIELDS])
def test_a_bad_field_is_refused_at_that_field_with_its_reason(bad):
    with pytest.raises(SpecError) as raised:
        load_spec(read_document(bad.body))
    faults = [(fault.location, fault.reason) for fault in raised.value.faults]
    assert [field for field, _ in faults] == [bad.field], faults
    assert bad.words in faults[0][1], faults
