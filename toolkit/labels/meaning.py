"""What a sample means, and refusing to mix samples that mean different things.

A sample's numbers only mean something together with the label parameters and the grid they were made
with: ``future`` row 3 is 6 m ahead at a 2 m keyframe spacing and 19.5 m ahead at 6.5 m; a model trained
on one predicts waypoints at its own spacing whatever the store holds. Training on stores of different
kinds, validating on another kind, or evaluating a model on stores made differently would mix them
silently. Every place that brings samples of two origins together (the training stores and ``--val``;
a checkpoint and the stores eval and predict use it on) compares them here, in one place.

    meaning = sample_meaning(store.attrs["label_params"], store.attrs["grid"])
    check_same_meaning([("model", model_meaning), (str(store.path), meaning)], "...what to do")

What counts (:data:`MEANING_FIELDS`): the keyframe spacing and the number of future waypoints (together
the horizon), whether the ground truth starts at the current keyframe, the number of past keyframes,
the local route's length in vertices, and every field of the BEV grid. What does not: ``min_past``
(which samples exist, not what one means), ``road_width_m`` and ``target_scale`` (the loader and the
predictors redraw masks and targets with their own), and the route tracker's search windows.
"""

from __future__ import annotations

from typing import Sequence

from ..errors import ConfigError

Value = float | int | bool

MEANING_FIELDS = ("keyframe_spacing_m", "num_future", "include_current", "num_past", "route.points")
"""The label parameters that change what a sample's arrays mean (dotted: a field of a nested section)."""

GRID_FIELDS = ("x_min_m", "y_min_m", "z_min_m", "x_max_m", "y_max_m", "z_max_m", "cell_m")
"""The BEV grid's fields (``toolkit.grid.BevGrid``), compared as ``grid.<field>``."""


def sample_meaning(label_params: dict, grid: dict) -> dict[str, Value]:
    """The parameters that decide what a sample means, flat: ``{"keyframe_spacing_m": 2.0, …,
    "grid.cell_m": 0.16}``, from the ``label_params`` and ``grid`` dicts a store's attributes (or a
    checkpoint) carry. A field missing from the dicts is missing here (and then not compared)."""
    out: dict[str, Value] = {}
    for name in MEANING_FIELDS:
        section, _, field = name.rpartition(".")
        holder = label_params.get(section, {}) if section else label_params
        if isinstance(holder, dict) and field in holder:
            out[name] = holder[field]
    for field in GRID_FIELDS:
        if field in grid:
            out[f"grid.{field}"] = float(grid[field])
    return out


def meaning_differences(a: dict[str, Value], b: dict[str, Value]) -> list[tuple[str, Value, Value]]:
    """(field, value in ``a``, value in ``b``) for every field both have and that differs, in
    :data:`MEANING_FIELDS` then grid order. Numbers compare exactly (they are stored, not computed)."""
    return [(k, a[k], b[k]) for k in a if k in b and _differ(a[k], b[k])]


def _differ(x: Value, y: Value) -> bool:
    if isinstance(x, bool) or isinstance(y, bool):
        return bool(x) != bool(y)
    return float(x) != float(y)


def _show(v: Value) -> str:
    return str(v).lower() if isinstance(v, bool) else f"{v:g}"


def describe_differences(diffs: list[tuple[str, Value, Value]], a_name: str, b_name: str) -> str:
    """``keyframe_spacing_m 2 (a) vs 6.5 (b), num_future 10 vs 12``: the names on the first field only."""
    parts = []
    for i, (k, x, y) in enumerate(diffs):
        parts.append(f"{k} {_show(x)} ({a_name}) vs {_show(y)} ({b_name})" if i == 0 else f"{k} {_show(x)} vs {_show(y)}")
    return ", ".join(parts)


def check_same_meaning(named: Sequence[tuple[str, dict[str, Value]]], what: str, todo: str) -> None:
    """Refuse, in one line, when any of ``named`` ((name, :func:`sample_meaning`) pairs) differs from
    the first: ``"{what}: …differences…; {todo}"`` naming the first that differs and the numbers.

    Args:
        what: what disagrees, e.g. "the stores label their samples differently".
        todo: what the user should do, e.g. "ingest them with the same --keyframe-spacing".
    """
    if not named:
        return
    ref_name, ref = named[0]
    for name, meaning in named[1:]:
        diffs = meaning_differences(ref, meaning)
        if diffs:
            raise ConfigError(f"{what}: {describe_differences(diffs, ref_name, name)}; {todo}")
