"""The schemas that check an FMU state from outside (fmu_common/state_schema.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_common.state_codec import decode_state, encode_state
from fmu_common.state_schema import array, finite, integer, items, like, list_of, optional, real, record

TEMPLATE = {"W": np.zeros(3), "n": 2, "t": 0.5, "ok": True, "name": "x", "none": None,
            "pair": [1.0, 2.0]}


def test_a_state_made_like_the_template_fits_also_after_the_codec():
    schema = like(TEMPLATE)
    assert schema(TEMPLATE, "s") is None
    assert schema(decode_state(encode_state(TEMPLATE)), "s") is None


@pytest.mark.parametrize("field, value, words", [
    ("W", np.zeros(4), "s.W is a float64 array of shape (4,), not a float64 array of shape (3,)"),
    ("W", np.zeros(3, dtype="float32"), "float32 array"),
    ("W", [0.0, 0.0, 0.0], "s.W is a list"),
    ("n", 2.0, "s.n = 2.0 is not an integer"),
    ("n", True, "is not an integer"),
    ("t", "0.5", "s.t = '0.5' is not a number"),
    ("ok", 1, "s.ok = 1 is not a bool"),
    ("name", 3, "is not a string"),
    ("none", 0, "s.none = 0 is not None"),
    ("pair", [1.0], "s.pair is not a list of 2 items"),
    ("pair", [1.0, "2"], "s.pair[1] = '2' is not a number"),
])
def test_each_field_of_the_wrong_kind_is_named(field, value, words):
    assert words in like(TEMPLATE)({**TEMPLATE, field: value}, "s")


def test_a_record_names_missing_and_unexpected_fields():
    state = {k: v for k, v in TEMPLATE.items() if k != "n"}
    state["extra"] = 1
    assert like(TEMPLATE)(state, "s") == ("s does not have the fields expected (missing: n; "
                                          "unexpected: extra)")


def test_ranges_lengths_finiteness_and_options():
    assert integer(0, 5)(6, "k") == "k = 6 is outside [0, 5]"
    assert integer(0, 5)(5, "k") is None
    assert finite(math.inf, "t") == "t = inf is not a finite number"
    assert real(math.nan, "loss") is None
    assert list_of(real, lengths=(6, 8))([0.0] * 7, "W") == "W holds 7 items, not 6 or 8"
    assert list_of(items(finite, real))([[0.0, 1.0], [math.nan, 1.0]], "h") == "h[1][0] = nan is not a finite number"
    assert optional(array("float64", (None, 2)))(np.zeros((5, 2)), "x") is None
    assert optional(array("float64", (None, 2)))(None, "x") is None
    assert record({"a": real})({"a": 1}, "r") is None
