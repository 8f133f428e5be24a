"""JSON Schemas of every file format topotraj writes (map, shard store, eval report, train config).

The ``*.json`` files beside this module are the documented contract; :func:`errors` checks a
document against one of them with the ``jsonschema`` package (draft 2020-12).
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources


@cache
def load(name: str) -> dict:
    """The schema called ``name`` ("map", "shard", "eval-report", …) as a dict."""
    return json.loads(resources.files(__name__).joinpath(f"{name}.schema.json").read_text())


@cache
def _registry():
    """Every schema of this folder by its ``$id``, so one may ``$ref`` another."""
    from referencing import Registry, Resource

    docs = [json.loads(f.read_text()) for f in resources.files(__name__).iterdir() if f.name.endswith(".schema.json")]
    return Registry().with_resources((d["$id"], Resource.from_contents(d)) for d in docs if "$id" in d)


def errors(name: str, document: object) -> list[str]:
    """Every way ``document`` breaks schema ``name``, one readable line each (empty: valid)."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(load(name), registry=_registry())
    out = []
    for e in sorted(validator.iter_errors(document), key=lambda e: list(e.path)):
        where = "/".join(str(p) for p in e.path) or "(top level)"
        out.append(f"{where}: {e.message}")
    return out
