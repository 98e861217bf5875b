"""The names of the random built-in object families and what a name says of its object, without
building it (the meshes are in :mod:`singleshot6d.data.meshes`; the config resolvers need the names).

``shape_<n>``: a box body with random primitives; ``form_<n>``: an object of the kind
``FORM_KINDS[n % 5]``, of which only the ``symmetric`` kind has a rotational symmetry.
"""
from __future__ import annotations

import re

#: Names of the random family of boxes with parts: ``shape_0``, ``shape_1``, …
SHAPE_NAME = re.compile(r"shape_(\d+)")
#: Names of the family of varied proportions: ``form_0``, ``form_1``, …
FORM_NAME = re.compile(r"form_(\d+)")
#: The kinds of ``form_<n>``, taken in turn: kind ``FORM_KINDS[n % 5]``.
FORM_KINDS = ("flat", "long", "round", "symmetric", "thin")


def form_kind(n: int) -> str:
    """The kind of ``form_<n>`` (:data:`FORM_KINDS`)."""
    return FORM_KINDS[n % len(FORM_KINDS)]


def is_symmetric_builtin(name: str) -> bool:
    """``name`` is a random built-in with a rotational symmetry (its ADD is ADD-S): the symmetric
    ``form_<n>``."""
    form = FORM_NAME.fullmatch(name)
    return form is not None and form_kind(int(form.group(1))) == "symmetric"
