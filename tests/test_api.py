"""The package's public names resolve to the functions of their modules (lazy re-exports)."""

import importlib

import hipcal


def test_every_public_name_resolves():
    for name in hipcal.__all__:
        obj = getattr(hipcal, name)
        assert obj is not None, name
        where = hipcal._WHERE.get(name)
        if where is not None:
            assert obj is getattr(importlib.import_module(f"hipcal.{where}"), name)


def test_unknown_name_is_an_attribute_error():
    try:
        hipcal.no_such_thing  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("expected AttributeError")
