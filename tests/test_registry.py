"""The model table: one registry from which the schema, the CLI help and the docs are checked."""

from __future__ import annotations

import pytest
from conftest import PROJECT

from topotraj.models.config import load_config
from topotraj.models.zoo.registry import MODEL_NAMES, MODELS, NEEDS_FIT, ModelEntry, model_entry, register_model
from topotraj.schemas import load as load_schema
from topotraj.toolkit.errors import ConfigError


def test_schema_enum_is_the_registry():
    enum = load_schema("train-config")["properties"]["model"]["properties"]["name"]["enum"]
    assert enum == list(MODEL_NAMES) == list(MODELS)


def test_every_entry_resolves_to_callables():
    for entry in MODELS.values():
        assert callable(entry.load_builder()), entry.name
        fit = entry.load_fit()
        assert (fit is not None) == (entry.name in NEEDS_FIT) and (fit is None or callable(fit))
    assert set(NEEDS_FIT) == {"multipath", "covernet", "topotraj-diffusion", "topotraj-flow"}


def test_docs_table_names_every_model():
    text = (PROJECT / "docs" / "training.md").read_text()
    missing = [n for n in MODEL_NAMES if f"`{n}`" not in text]
    assert not missing, f"docs/training.md lists no row for {missing}"


def test_an_unknown_name_is_one_line_with_the_choices():
    with pytest.raises(ConfigError, match="unknown model 'nope'; choose one of topotraj, heatmap-only"):
        model_entry("nope")
    with pytest.raises(ConfigError, match=r"model\.name"):
        load_config("lite", ["model.name=nope"])


def test_a_name_registers_once_and_refs_are_module_function():
    with pytest.raises(ValueError, match="registered twice"):
        register_model(ModelEntry("mtp", "again", "mtp:build_mtp"))
    with pytest.raises(ValueError, match="not 'module:function'"):
        register_model(ModelEntry("x-new", "bad ref", "mtp.build_mtp"))
    assert "x-new" not in MODELS


def test_config_literals_are_the_schema_enums():
    import typing

    from topotraj.models import config
    from topotraj.toolkit.eval.metrics import Variant

    props = load_schema("train-config")["properties"]
    checked = 0
    for section, cls in (("model", config.ModelConfig), ("train", config.TrainConfig)):
        hints = typing.get_type_hints(cls, vars(config) | {"Variant": Variant})
        for name, hint in hints.items():
            if typing.get_origin(hint) is typing.Literal:
                assert list(typing.get_args(hint)) == props[section]["properties"][name]["enum"], f"{section}.{name}"
                checked += 1
    assert checked == 6  # multipath_loss, diffusion_schedule, sample_start, amp, channels_last, val_metric


def test_the_loader_augments_with_the_config_numbers():
    from topotraj.models.config import AugmentConfig, load_config

    data = pytest.importorskip("topotraj.models.data")  # imports torch
    assert data.Augment is AugmentConfig and load_config("lite").augment == data.Augment()
