"""The public face: every name that `visgrasp.__all__` promises can be reached."""

from __future__ import annotations

import pytest

import visgrasp


@pytest.mark.parametrize("name", sorted(visgrasp.__all__))
def test_every_exported_name_resolves(name):
    obj = getattr(visgrasp, name)
    assert obj is not None
    if isinstance(obj, type):  # a lazily imported class comes from the module it names
        assert obj.__name__ == name


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_thing"):
        visgrasp.no_such_thing  # noqa: B018
