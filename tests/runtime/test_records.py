"""runtime/records.py: keyword-only named tuples (no positional filling, a fast ``_replace``)."""

from __future__ import annotations

import copy
import pickle
import random
from typing import NamedTuple

import pytest

from chairpilot.runtime.records import keyword_only


@keyword_only
class Sample(NamedTuple):
    a: float
    b: str = "b"
    type: int = 0  # a field may shadow a builtin used by the generated code
    self: tuple = ()


Plain = NamedTuple("Plain", [(n, object) for n in Sample._fields])


def test_built_by_keyword_with_defaults():
    s = Sample(a=1.0)
    assert s == (1.0, "b", 0, ()) and s.a == 1.0 and s.b == "b"
    assert Sample(a=2.0, self=(1,), type=3, b="x") == (2.0, "x", 3, (1,))


def test_positional_missing_and_unknown_fields_are_refused():
    with pytest.raises(TypeError):
        Sample(1.0)
    with pytest.raises(TypeError):
        Sample(b="x")  # a is required
    with pytest.raises(TypeError):
        Sample(a=1.0, c=2)


def test_replace_is_keyword_only_and_agrees_with_namedtuples():
    rng = random.Random(3)
    s = Sample(a=1.0, b="x", type=2, self=(3,))
    p = Plain(*s)
    for _ in range(200):
        names = rng.sample(Sample._fields, rng.randint(0, len(Sample._fields)))
        changes = {n: rng.random() for n in names}
        assert tuple(s._replace(**changes)) == tuple(p._replace(**changes))
        assert type(s._replace(**changes)) is Sample
    with pytest.raises(TypeError):
        s._replace(no_such_field=1)
    with pytest.raises(TypeError):
        s._replace(5.0)
    assert s._replace() == s and s._replace() is not s


def test_pickle_copy_and_make_still_work():
    s = Sample(a=1.0, b="x")
    for other in (pickle.loads(pickle.dumps(s)), copy.copy(s), copy.deepcopy(s),
                  Sample._make(tuple(s))):
        assert other == s and type(other) is Sample


def test_only_named_tuples_are_accepted():
    class NotATuple:
        pass

    with pytest.raises(TypeError):
        keyword_only(NotATuple)
