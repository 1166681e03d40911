"""The order tests/conftest.py gives the modules (the longest first, for two workers under
``--dist loadscope --no-loadscope-reorder``): it names modules that exist, and it moves whole
modules without changing the order of the tests inside them."""

from __future__ import annotations

from types import SimpleNamespace

from conftest import LONGEST_FIRST, ROOT, pytest_collection_modifyitems


def test_every_module_named_exists_once():
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)
    missing = [m for m in LONGEST_FIRST if not (ROOT / m).is_file()]
    assert not missing, f"tests/conftest.py LONGEST_FIRST names modules that are gone: {missing}"


def test_the_named_modules_go_first_and_each_module_keeps_its_order():
    first, second = LONGEST_FIRST[0], LONGEST_FIRST[1]
    ids = ["tests/a.py::t1", f"{second}::t1", "tests/a.py::t2", f"{first}::t1", "tests/b.py::t",
           f"{second}::t2", f"{first}::t2"]
    items = [SimpleNamespace(nodeid=i) for i in ids]
    pytest_collection_modifyitems(None, items)
    assert [i.nodeid for i in items] == [f"{first}::t1", f"{first}::t2", f"{second}::t1",
                                         f"{second}::t2", "tests/a.py::t1", "tests/a.py::t2",
                                         "tests/b.py::t"]
