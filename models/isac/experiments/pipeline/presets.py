"""Pipeline configurations: the ``tiny``, ``quick``, ``medium`` and ``paper`` presets and
``CONFIG.toml`` files.

A pipeline configuration is a nested mapping with one section per concern:

``seed``
    The master seed. Every stage derives its own seeds from it (documented per stage).
``sensor``
    ``"raytraced"`` (Sionna RT channels, the learned F_loc and F_ckm; the paper) or
    ``"analytic"`` (the CRLB sensor and analytic CKM of issue 3; dataset, training and
    evaluation are then skipped).
``isac``
    Overrides of :class:`fgraph_models.isac.IsacConfig` fields (``alpha``, ``q_goal``, ``sigma_w``
    ...).
``dataset`` ``training`` ``evaluation`` ``table`` ``horizon`` ``trajectory``
    The options of each stage (see ``docs/reproduce.md``).

``tiny`` is CI's end-to-end case (tens of ray-traced positions, one epoch, a few closed-loop
steps); ``quick`` is README's first command (about 15 minutes on a 2-core CPU); ``medium``
trains on 15,000 positions with a wider F_loc and runs Table I at N = 1000 over 5 seeds and the
horizon sweep over 10 seeds (sized for at most 90 minutes on a 2-core CPU, see
``docs/reproduce.md``); ``paper`` is the paper's configuration (Sec. V: 20,000 positions,
ResNet-34, 200 epochs, N = 1000, 10 seeds).

A ``CONFIG.toml`` names the preset it starts from (``preset = "quick"``, default ``quick``) and
overrides any field::

    preset = "quick"
    seed = 7
    [isac]
    alpha = 1e-5
    [table]
    seeds = 5
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any

#: Every fixed allocation k in K, each with AIF-u: the references "adaptive sensing beats
#: every fixed allocation" is read against.
FIXED_K_METHODS = tuple(f"fixed_k_{k}" for k in range(50, 401, 50))
#: Table I's methods: the paper's three, the one-step greedy-u beside the literal dead-beat one
#: (``aif_k_greedy_u_h1``, see ``fgraph_models.isac.model.policies``) and every fixed k.
METHODS = ("aif", "prior_k_aif_u", "aif_k_greedy_u", "aif_k_greedy_u_h1", *FIXED_K_METHODS)
PAPER_METHODS = ("aif", "prior_k_aif_u", "aif_k_greedy_u")
#: The horizon sweep's methods beyond ``quick``: the paper's three and the one-step greedy-u.
HORIZON_METHODS = (*PAPER_METHODS, "aif_k_greedy_u_h1")
SECTIONS = ("isac", "dataset", "training", "evaluation", "table", "horizon", "trajectory")
TOP_LEVEL = ("name", "seed", "sensor", *SECTIONS)
SENSORS = ("raytraced", "analytic")

_PAPER: dict[str, Any] = {
    "name": "paper",
    "seed": 0,
    "sensor": "raytraced",
    "isac": {"n_steps": 1000, "horizon": 10},
    # radio.dataset_presets (split sizes, chunk size, rays) + overrides; threads=None: all
    "dataset": {"preset": "paper", "positions": None, "samples_per_src": None,
                "chunk_size": None, "threads": None, "scene": {}},
    # fgraph_models.isac.learning.training.TrainConfig.preset(...) + TrainConfig field overrides
    "training": {"preset": "paper"},
    "evaluation": {"seed": 1234, "map_ks": [50, 200, 400]},
    "table": {"seeds": 10, "methods": list(METHODS), "shard_runs": 10},
    "horizon": {"horizons": [1, 5, 10, 15, 20], "seeds": 10,
                "methods": list(HORIZON_METHODS), "n_steps": 1000, "shard_runs": 10},
    # n_steps None: the run length of the ``isac`` section. The k trace: F_loc's error measured
    # at ``error_points`` points of the reference line (ray traced once, ``error_draws`` noise
    # draws each, noise seed ``error_seed``) at ``error_k`` (None: ``map_k``), beside the chosen
    # k (their Spearman correlation); error_points 0 switches it off
    "trajectory": {"seed": 0, "method": "aif", "map_k": 200, "n_steps": None,
                   "error_points": 201, "error_draws": 20, "error_seed": 4321, "error_k": None},
}

_QUICK: dict[str, Any] = copy.deepcopy(_PAPER)
_QUICK.update(
    name="quick",
    isac={"n_steps": 200, "horizon": 10},
    # the dataset module's quick preset: 6000 positions (4000 / 1500 / 500), 1e5 rays; one LLVM
    # thread per worker process (bitwise reproducible tracing, all cores busy): the dataset's
    # chunks and the closed loop's ray-traced sensor run on the executor's workers
    dataset={**_PAPER["dataset"], "preset": "quick", "threads": 1},
    # the training module's quick preset: ResNet-18 at width 16, 60 cosine Stage-1 epochs
    training={"preset": "quick"},
    # 12 methods × 3 seeds = 36 runs in 2 shards, one per worker (a step's cost is mostly
    # per shard, docs/reproduce.md)
    table={"seeds": 3, "methods": list(METHODS), "shard_runs": 18},
    # 300 steps: the cost of a short horizon builds up over the run (at 100 steps T = 1 and
    # T = 10 are hard to tell apart; the analytic sensor shows the same), ~3 min ray-traced
    horizon={"horizons": [1, 5, 10, 15, 20], "seeds": 2, "methods": list(PAPER_METHODS),
             "n_steps": 300, "shard_runs": 15},
    # Fig. 2 over the whole reference line (N = 1000, one run: ~2 min ray-traced)
    trajectory={**_PAPER["trajectory"], "n_steps": 1000},
)

_MEDIUM: dict[str, Any] = copy.deepcopy(_PAPER)
_MEDIUM.update(
    name="medium",
    isac={"n_steps": 1000, "horizon": 10},
    # the dataset module's medium preset: 16,000 positions (11,000 / 4,000 / 1,000), 1e5 rays
    dataset={**_PAPER["dataset"], "preset": "medium", "threads": 1},
    # the training module's medium preset: ResNet-18 at width 24, 40 cosine Stage-1 epochs
    training={"preset": "medium"},
    # 12 methods × 5 seeds = 60 runs of N = 1000 in 2 shards, one per worker
    table={"seeds": 5, "methods": list(METHODS), "shard_runs": 30},
    # 4 methods × 10 seeds × 5 horizons = 200 runs of 500 steps in 4 shards (2 rounds)
    horizon={"horizons": [1, 5, 10, 15, 20], "seeds": 10, "methods": list(HORIZON_METHODS),
             "n_steps": 500, "shard_runs": 50},
    trajectory={**_PAPER["trajectory"], "n_steps": 1000},
)

_TINY: dict[str, Any] = copy.deepcopy(_PAPER)
_TINY.update(
    name="tiny",
    isac={"n_steps": 4, "horizon": 3},
    dataset={**_PAPER["dataset"], "preset": "tiny", "threads": 1},
    training={"preset": "tiny"},
    evaluation={"seed": 1234, "map_ks": [50, 400]},
    table={"seeds": 2, "methods": list(METHODS), "shard_runs": 6},
    horizon={"horizons": [1, 3], "seeds": 2, "methods": list(PAPER_METHODS), "n_steps": 4,
             "shard_runs": 6},
    trajectory={**_PAPER["trajectory"], "error_points": 5, "error_draws": 3},
)

PRESETS: dict[str, dict[str, Any]] = {"tiny": _TINY, "quick": _QUICK, "medium": _MEDIUM,
                                      "paper": _PAPER}


def preset(name: str) -> dict[str, Any]:
    """A fresh copy of the named preset (``tiny``, ``quick``, ``medium`` or ``paper``).

    Raises:
        ValueError: an unknown preset name.
    """
    if name not in PRESETS:
        raise ValueError(f"preset {name!r} is unknown; choose one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any], *,
          source: str = "overrides", allow_plugins: bool = False) -> dict[str, Any]:
    """``base`` with ``overrides`` applied section by section, validated.

    Top-level keys must be known (:data:`TOP_LEVEL`); keys inside the stage sections must exist
    in the ``paper`` preset (the full schema), and ``isac`` keys must be
    :class:`fgraph_models.isac.IsacConfig` fields when that class is importable. The result is
    then checked value by value (:func:`validate`); ``allow_plugins`` admits method keys that
    name code (``package.module:factory``), which are never imported here.

    Raises:
        ValueError: an unknown section or key, or a refused value, naming it and ``source``.
    """
    out = copy.deepcopy(dict(base))
    for key, value in overrides.items():
        if key == "preset":
            continue
        if key not in TOP_LEVEL:
            raise ValueError(f"{source}: unknown top-level key {key!r}; known: {list(TOP_LEVEL)}")
        if key in SECTIONS:
            if not isinstance(value, Mapping):
                raise ValueError(f"{source}: [{key}] must be a table of options")
            allowed = _allowed_keys(key)
            for option in value:
                if allowed is not None and option not in allowed:
                    raise ValueError(f"{source}: unknown option {key}.{option}; "
                                     f"known: {sorted(allowed)}")
            current = out.get(key, {})
            if key in ("dataset", "training") and value.get("preset", current.get("preset")) \
                    != current.get("preset"):  # another base preset: drop the old overrides
                current = {k: (value["preset"] if k == "preset" else None)
                           for k in _PAPER[key]}
            out[key] = {**current, **copy.deepcopy(dict(value))}
        else:
            out[key] = value
    validate(out, source=source, allow_plugins=allow_plugins)
    return out


def _allowed_keys(section: str) -> set[str] | None:
    import dataclasses

    if section == "isac":
        try:
            from fgraph_models.isac.model.config import IsacConfig
        except ImportError:
            return None
        return {f.name for f in dataclasses.fields(IsacConfig)}
    if section == "training":
        try:
            from fgraph_models.isac.learning.training import TrainConfig
        except ImportError:
            return None
        return {"preset"} | {f.name for f in dataclasses.fields(TrainConfig)}
    return set(_PAPER[section])


def validate(config: Mapping[str, Any], *, source: str = "config",
             allow_plugins: bool = False) -> None:
    """Checks every value of ``config`` against the schema
    (:func:`fgraph_models.isac.experiments.pipeline.schema.check_config`): types, ranges,
    methods, the stages' resolved settings and the estimated memory.

    Raises:
        ValueError: naming the offending key and ``source``.
    """
    from fgraph_models.isac.experiments.pipeline.schema import ConfigError, check_config

    try:
        check_config(config, sensors=SENSORS, preset_names=sorted(PRESETS),
                     allow_plugins=allow_plugins)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def load(spec: str | Path, *, allow_plugins: bool = False) -> dict[str, Any]:
    """The configuration named by ``spec``: a preset name or the path of a ``CONFIG.toml``.

    A configuration file is data: it never imports or runs code. Method keys that name code
    (``package.module:factory``) are refused unless ``allow_plugins``.

    Raises:
        ValueError: an unknown preset, a missing or malformed file, or an invalid field.
    """
    spec_str = str(spec)
    if spec_str in PRESETS:
        return preset(spec_str)
    path = Path(spec_str)
    if path.suffix != ".toml":
        raise ValueError(f"--preset {spec_str!r} is neither a preset ({sorted(PRESETS)}) "
                         "nor a .toml file")
    if not path.is_file():
        raise ValueError(f"configuration file {path} does not exist")
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"configuration file {path} is not valid TOML: {err}") from err
    base = data.get("preset", "quick")
    if not isinstance(base, str) or base not in PRESETS:
        raise ValueError(f"{path}: preset must be one of {sorted(PRESETS)}, got {base!r}")
    config = merge(preset(base), data, source=str(path), allow_plugins=allow_plugins)
    if "name" not in data:
        config["name"] = f"{base}+{path.stem}"
    return config
