"""The detect/ module paths that issue 11 split still resolve their names, each access warning
with the new home; a name that never existed there is an AttributeError."""

import importlib

import pytest

CASES = [
    ("visgrasp.detect.aruco", "ArucoSizer", "visgrasp.detect.sizing"),
    ("visgrasp.detect.aruco", "refine_corners_by_edges", "visgrasp.detect.marker"),
    ("visgrasp.detect.mask_sizing", "fit_upright", "visgrasp.detect.world_fit"),
    ("visgrasp.detect.mask_sizing", "refine_mask_in_box", "visgrasp.detect.sizing"),
]


@pytest.mark.parametrize(("old", "name", "home"), CASES)
def test_old_path_resolves_with_a_warning_naming_the_new_home(old, name, home):
    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=f"import {name} from {home}"):
        obj = getattr(module, name)
    assert obj is getattr(importlib.import_module(home), name)


def test_unknown_name_is_an_attribute_error():
    module = importlib.import_module("visgrasp.detect.aruco")
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018
