"""Training configuration: typed sections loaded from TOML and checked against ``schemas/train-config``.

    cfg = load_config("lite", overrides=["train.epochs=5", "model.name=mtp"])

A name is a shipped profile (``models/configs/<name>.toml``: ``paper``, ``lite``); anything else is a
path. ``--set section.key=value`` overrides take TOML values (``[1, 2]``, ``true``, ``"text"``; a bare
word is a string). Grid and label parameters are *not* configured here: they come from the stores
(an optional ``[grid]`` table only states what the config expects, and is checked against the data).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Sequence

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.errors import ConfigError, read_text

if TYPE_CHECKING:  # only annotations: the CLI imports this module at start, without numpy
    from topotraj.toolkit.eval.metrics import Variant
    from topotraj.toolkit.grid import BevGrid

PROFILES = ("paper", "lite")

# The choices of string-valued keys; schemas/train-config.schema.json lists the same (tests/test_registry.py checks).
MultipathLoss = Literal["mtp", "gmm"]
AmpMode = Literal["auto", "bf16", "fp16", "off"]
ChannelsLast = Literal["auto", "on", "off"]
DiffusionSchedule = Literal["cosine", "linear"]
SampleStart = Literal["noise", "anchors"]


@dataclass(frozen=True)
class ModelConfig:
    """Architecture (SPEC §5–6). Widths are channels; the defaults are the paper's."""

    name: str = "topotraj"  # a name of models/zoo/registry.py (the schema's enum lists the same)
    past_channel: bool = False  # beyond the paper: the past trajectory as a 5th input channel
    history_frames: int = 0  # beyond the paper: the BEVs of N previous keyframes, motion-compensated (3·N planes more)
    stem_channels: int = 32
    stem_stride: int = 1
    blocks: tuple[int, ...] = (3, 6, 6, 3)
    planes: tuple[int, ...] = (24, 48, 64, 96)
    fpn_channels: tuple[int, ...] = (196, 128, 96)
    trunk_depth: int = 4
    trunk_relu: bool = False
    token_hidden: tuple[int, ...] = (256, 128)
    d_model: int = 64
    heads: int = 8
    ff: int = 128
    dropout: float = 0.1
    encoder_layers: int = 6
    decoder_layers: int = 6
    regression_widths: tuple[int, ...] = (512, 1024)
    fc_hidden: int = 4096
    modes: int = 3
    mtp_angle_deg: float = 5.0
    # "mtp": the reference (MTP loss on anchor + offset); "gmm": nearest anchor + Gaussian NLL
    multipath_loss: MultipathLoss = "mtp"
    covernet_epsilon_m: float = 0.5
    covernet_trajset: str = ""  # a .npy (S, T, 2) to load instead of building the set from the training GT
    covernet_top: int = 5
    # the generative decoders (topotraj-diffusion, topotraj-flow; models/zoo/generative.py)
    denoiser_layers: int = 4  # adaLN transformer blocks of the denoiser (width d_model, heads, ff)
    diffusion_schedule: DiffusionSchedule = "cosine"  # "cosine" | "linear" (topotraj-diffusion's training schedule, 1000 steps)
    anchors: int = 20  # k-means anchors fit on the training GT, the starts of sample_start = "anchors"
    num_samples: int = 20  # K samples per input (eval: --set model.num_samples=)
    sample_steps: int = 4  # DDIM / Euler steps per sample (eval: --set model.sample_steps=)
    sample_start: SampleStart = "noise"  # "noise" | "anchors": k-means anchors noised to level `truncate`
    truncate: float = 0.5  # the start's noise level as a fraction of the schedule (flow: start at t = 1 - truncate)
    cluster_m: float = 1.0  # samples within this mean point distance (m) form one mode
    sample_modes: int = 5  # modes returned, ranked by the share of samples in each


@dataclass(frozen=True)
class TrainConfig:
    """SPEC §7 schedule: one-cycle Adam (decoupled weight decay), β1 cycling, gradient clipping."""

    batch_size: int = 64
    epochs: int = 120
    lr: float = 3e-3
    div_factor: float = 10.0
    final_div_factor: float = 1e4  # final lr = lr / div_factor / final_div_factor = peak / 1e5
    pct_start: float = 0.4
    beta1_max: float = 0.95
    beta1_min: float = 0.85
    beta2: float = 0.999
    weight_decay: float = 0.01
    grad_clip: float = 10.0
    seed: int = 0
    workers: int = 0
    amp: AmpMode = "auto"  # auto (bf16 on CUDA, off on CPU) | bf16 | fp16 | off
    channels_last: ChannelsLast = "auto"  # auto (on CUDA) | on | off
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    val_metric: Variant = "paper"  # the aligned-distance variant of validation FDE
    val_batch_size: int = 64


REFERENCE_ROUTE_SHIFT_M = 1.5625
"""Reference-equivalent route shift: it drew ±0.25 m, divided by the 0.16 m cell (pixels) and added
that to metric coordinates, so the shift it trained with was ±0.25 / 0.16 = ±1.5625 m (SPEC §7)."""


@dataclass(frozen=True)
class AugmentConfig:
    """SPEC §7 augmentations (also the loader's ``models.data.Augment``). ``flip_p``: probability of a
    left-right flip of everything; ``route_shift_m``: the route alone is shifted along ego x by a constant
    uniform in ±this."""

    flip_p: float = 0.5
    route_shift_m: float = REFERENCE_ROUTE_SHIFT_M


@dataclass(frozen=True)
class LossConfig:
    heatmap: float = 1.0
    waypoint: float = 1.0
    road: float = 1.0
    classification: float = 1.0
    regression: float = 1.0
    denoise: float = 1.0  # the generative models' noise / velocity MSE (whitened units)


@dataclass(frozen=True)
class Config:
    profile: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    grid: dict[str, float] | None = None  # what the config expects of the stores' grid, if stated

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if d["grid"] is None:
            del d["grid"]
        return _lists(d)

    def with_model(self, name: str) -> Config:
        return replace(self, model=replace(self.model, name=name))


_SECTIONS = {"model": ModelConfig, "train": TrainConfig, "augment": AugmentConfig, "loss": LossConfig}


def _lists(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _lists(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_lists(v) for v in obj]
    return obj


def profile_path(name: str) -> Path:
    return Path(str(resources.files("topotraj.models").joinpath("configs").joinpath(f"{name}.toml")))


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(read_text(path, f"a shipped profile ({', '.join(PROFILES)}) or a TOML file", ConfigError))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config {path} is not valid TOML: {e}") from None


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string


def apply_overrides(doc: dict, overrides: Sequence[str]) -> dict:
    """``section.key=value`` strings applied to a config document (a copy)."""
    doc = json.loads(json.dumps(doc))
    for item in overrides:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: write section.key=value, e.g. --set train.epochs=20")
        doc.setdefault(parts[0], {})
        if not isinstance(doc[parts[0]], dict):
            raise ConfigError(f"--set {item!r}: {parts[0]} is not a section")
        doc[parts[0]][parts[1]] = _parse_value(value.strip())
    return doc


def config_from_dict(doc: dict, where: str) -> Config:
    """Validate ``doc`` against the schema and build the typed config; one line naming the key otherwise."""
    problems = schema_errors("train-config", doc)
    if problems:
        raise ConfigError(
            f"{where}: {problems[0].replace('/', '.', 1)}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")
        )
    _check_values(doc, where)
    kwargs: dict[str, Any] = {"profile": doc.get("profile", "custom")}
    for section, cls in _SECTIONS.items():
        values = dict(doc.get(section, {}))
        for f in fields(cls):
            if f.name in values and isinstance(values[f.name], list):
                values[f.name] = tuple(values[f.name])
        kwargs[section] = cls(**values)
    if "grid" in doc:
        kwargs["grid"] = dict(doc["grid"])
    return Config(**kwargs)


def _check_values(doc: dict, where: str) -> None:
    """What the schema cannot say: every number finite (``--set train.lr=nan`` parses as a TOML float and
    passes ``exclusiveMinimum``), and attention heads that divide the model width."""
    for section, values in doc.items():
        for key, v in values.items() if isinstance(values, dict) else []:
            for x in v if isinstance(v, list) else [v]:
                if isinstance(x, float) and not math.isfinite(x):
                    raise ConfigError(f"{where}: {section}.{key} = {x}: must be a finite number")
    model = doc.get("model", {})
    d_model, heads = model.get("d_model", ModelConfig.d_model), model.get("heads", ModelConfig.heads)
    if d_model % heads:
        raise ConfigError(
            f"{where}: model.heads = {heads} does not divide model.d_model = {d_model} (attention splits the width "
            f"into equal heads); choose heads among {', '.join(str(h) for h in range(1, d_model + 1) if d_model % h == 0)}"
        )


def load_config(name_or_path: str | Path = "lite", overrides: Sequence[str] = ()) -> Config:
    """A shipped profile by name, or a TOML file, with ``--set`` overrides applied; validated."""
    text = str(name_or_path)
    path = profile_path(text) if text in PROFILES else Path(text)
    if text not in PROFILES and path.suffix.lower() != ".toml":
        raise ConfigError(f"config {text} is neither a shipped profile ({', '.join(PROFILES)}) nor a .toml file")
    doc = _read_toml(path)
    doc = apply_overrides(doc, overrides)
    return config_from_dict(doc, f"config {text}" + (" with --set " + " ".join(overrides) if overrides else ""))


def check_grid(cfg: Config, grid: BevGrid, where: str) -> None:
    """Refuse a config that states a grid other than the data's, naming the numbers that differ."""
    if not cfg.grid:
        return
    diff = [f"{k} {v:g} (config) vs {d:g} ({where})" for k, v, d in grid.differences(cfg.grid)]
    if diff:
        raise ConfigError(
            f"the config's grid does not match {where}: {', '.join(diff)}; ingest with that grid or drop [grid] from the config"
        )


def dumps_toml(doc: dict) -> str:
    """A config document as TOML (flat scalars and lists in one level of tables: all a config holds)."""

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines = [f"{k} = {val(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {val(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
