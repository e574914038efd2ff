"""Sweep definitions: frozen, validated dataclasses, loaded from TOML/JSON or a preset.

A sweep is the product of degradation intensities ``R`` and filter configurations, each
flown for the same ``episodes`` seeded episodes (episode ``k`` flies the traffic of seed
``seed + k`` in *every* configuration, so differences between configurations are paired):

* filter ``"none"``: one configuration per ``R`` (the nominal policy under degradation);
* filters ``"observation"``, ``"action"`` and ``"predictive"``: one per ``R`` and per
  ``(R_max, alpha_s)`` of the union of the ``filter_grid`` tables (each table is a product
  ``R_max x alpha_s``; duplicates count once). The action filter also uses ``gamma``.

File format (every key optional except ``name`` and ``R``; unknown keys are a
``TypeError``, values out of range a ``ValueError``, both before anything runs; the limits
are the ``MAX_*`` constants of this module and of :mod:`uas_sep_env.config`)::

    name = "paper"             # [A-Za-z0-9._-]+, no leading dot: results/<name>.jsonl by default
    episodes = 100             # per configuration
    seed = 0                   # episode k flies the traffic of seed + k (<= 2**32 - 1)
    R = [0.0, 0.05, 1.0]       # or {start = 0.0, stop = 1.0, step = 0.05}
    filters = ["none", "observation", "action"]   # also "predictive", "predictive_nominal",
                                                  # "predictive_row", "observation+predictive"
    gamma = 0.2                # DT-CBF decay rate, in (0, 1)
    solver = "paper"           # worst-case solver: "paper" | "exact"

    [[filter_grid]]            # R_max in [0, 1] x alpha_s in (0, 3600] (s)
    R_max = [0.1, 0.4, 0.5, 0.7, 1.0]
    alpha_s = [5.0]

    [policy]                   # "ppo" | "ppo_untrained" | "hold" | "rule" | "random"
    kind = "ppo"
    checkpoint = ""            # "" = the shipped checkpoint
    deterministic = true       # argmax actions (PPO)

    [degradation]              # the GNSS degradation the env applies
    model = "deterministic"    # "deterministic" (adversarial) | "probabilistic" | "uniform"
    adversary = "hide_danger"  # "hide_danger" (paper) | "show_danger"
    kappa_pos_m = 60.0         # (0, 10000] m
    kappa_speed_mps = 2.0      # (0, 100] m/s
    alpha_s = 5.0              # the adversary's criticality weight (not the filters'), (0, 3600] s

    [env]
    scenario = ""              # .toml/.json scenario file; "" = the default scenario
    sensing_range_m = 750.0    # (0, 50000] m
    num_intruders = 8          # 1 .. 64
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from uas_sep_env.config import MAX_NUM_INTRUDERS, MAX_SENSING_RANGE_M
from uas_sep_env.files import read_json_or_toml
from uas_sep_env.validation import (
    MAX_SEED,
    check_choice,
    check_int,
    check_number,
    check_open_unit_interval,
    check_positive,
    check_unit_interval,
    is_real,
)

__all__ = [
    "FILTERS",
    "PAPER_FILTERS",
    "POLICY_KINDS",
    "TANH_KINDS",
    "PRESETS",
    "RunConfig",
    "FilterGrid",
    "PolicySpec",
    "DegradationSpec",
    "EnvSpec",
    "SweepDefinition",
    "load_sweep",
    "MAX_PLAN_EPISODES",
    "MAX_PLAN_CONFIGURATIONS",
    "MAX_NAME_LENGTH",
    "MAX_SEED",
    "MAX_ALPHA_S",
    "MAX_KAPPA_POS_M",
    "MAX_KAPPA_SPEED_MPS",
    "preset_path",
    "sweep_from_dict",
]

PAPER_FILTERS: tuple[str, ...] = ("none", "observation", "action")
"""The paper's filters (a sweep's default ``filters``)."""

FILTERS: tuple[str, ...] = (*PAPER_FILTERS, "predictive", "predictive_nominal", "predictive_row",
                            "observation+predictive")
"""Runtime safety filters a configuration can use. Beyond the paper's, the predictive action
filter of :mod:`uas_sep_env.stages.safety.predictive` at ``R_max``/``alpha_s`` with its
defaults: ``"predictive"`` (least-violating fallback), ``"predictive_nominal"`` (fallback to
the policy's action when no code is certified), ``"predictive_row"`` (the right-of-way
variant) and ``"observation+predictive"`` (the predictive filter on the degraded observation
inside the observation filter, as :class:`~uas_sep_env.stages.stack.StageStack` stacks them)."""

POLICY_KINDS: tuple[str, ...] = ("ppo", "ppo_untrained", "hold", "rule", "random")
"""Policies a sweep can fly: the PPO attention policy from a checkpoint, a freshly initialised
(untrained, seeded) one for development, and the baselines of :mod:`uas_sep_env.baselines`."""

TANH_KINDS: tuple[str, ...] = ("exact", "fast")
"""How a PPO network's activations are computed in a sweep: ``"exact"`` (:func:`torch.tanh`,
what :class:`~uas_sep_env.baselines.ppo.PPOPolicy` runs everywhere else) or ``"fast"``
(:func:`~uas_sep_env.baselines.network.fast_tanh`, ``2 sigmoid(2x) - 1``: the same function
within 3e-7 in float32, as the training recipes train with, and ~20 % cheaper a forward)."""

PRESETS: tuple[str, ...] = ("paper", "quick", "predictive", "robust")
"""Sweep files shipped in ``uas_sep_env/apps/experiments/sweeps/``."""

_SOLVERS = ("paper", "exact")
_MODELS = ("deterministic", "probabilistic", "uniform")
_ADVERSARIES = ("hide_danger", "show_danger")
_DIGITS = 10  # parameter values are rounded to this many decimals (grid keys are exact)

MAX_PLAN_EPISODES: int = 10_000_000
"""Most episodes a sweep may plan (configurations x episodes). The paper grid is 35,700
episodes (47 min here); 10 M would take about nine days, and its work units alone about
1.5 GB. The size is computed arithmetically before anything is materialised, so a larger plan
(``--dry-run`` included) is refused at once instead of exhausting memory."""

MAX_PLAN_CONFIGURATIONS: int = 100_000
"""Most configurations a sweep may list (R values x filter settings, counted as written,
before duplicates are merged). Building 100 k configurations takes about a second; an
``R`` range with a tiny ``step`` is sized against this before its values are built."""

MAX_NAME_LENGTH: int = 100
"""Longest sweep name (it names the default results file)."""

_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")


MAX_ALPHA_S: float = 3600.0
"""Largest barrier velocity weight (s), for the filters and the adversary: an hour of
look-ahead (the paper sweeps 1-20 s); beyond it the barrier's float32 terms lose meaning."""

MAX_KAPPA_POS_M: float = 10_000.0
"""Largest GNSS position error bound (m) -- more than ten sensing ranges."""

MAX_KAPPA_SPEED_MPS: float = 100.0
"""Largest GNSS speed error bound (m/s) -- almost three times the top speed."""


def _round(value: float) -> float:
    return round(float(value), _DIGITS)


def _values(value: Any, name: str, check: Any) -> tuple[float, ...]:
    """A non-empty, duplicate-free tuple of checked numbers (order kept)."""
    if is_real(value):
        value = [value]
    if not isinstance(value, list | tuple) or not value:
        raise TypeError(f"{name} must be a non-empty list of numbers, got {value!r}")
    out: dict[float, None] = {}  # ordered, with O(1) duplicate checks
    for i, v in enumerate(value):
        x = _round(check(v, f"{name}[{i}]"))
        if x in out:
            raise ValueError(f"{name} lists {x} twice")
        out[x] = None
    return tuple(out)


def _alpha(value: Any, name: str) -> float:
    return check_number(value, name, 0.0, MAX_ALPHA_S, "s", low_open=True)


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class RunConfig:
    """One point of a sweep: a filter and its parameters under degradation ``R``.

    Attributes:
        filter: ``"none"``, ``"observation"``, ``"action"`` or ``"predictive"``.
        R: True degradation intensity in [0, 1].
        R_max: Assumed bound in [0, 1] (``None`` for ``"none"``).
        alpha_s: Barrier velocity weight in s (``None`` for ``"none"``).
        gamma: DT-CBF decay rate in (0, 1) (action filter only, else ``None``).
    """

    filter: str
    R: float
    R_max: float | None = None
    alpha_s: float | None = None
    gamma: float | None = None

    def __post_init__(self) -> None:
        check_choice(self.filter, "filter", FILTERS)
        object.__setattr__(self, "R", _round(check_unit_interval(self.R, "R")))
        if self.filter == "none":
            if (self.R_max, self.alpha_s, self.gamma) != (None, None, None):
                raise ValueError("filter 'none' takes no R_max, alpha_s or gamma")
            return
        if self.R_max is None or self.alpha_s is None:
            raise ValueError(f"filter {self.filter!r} needs R_max and alpha_s")
        object.__setattr__(self, "R_max", _round(check_unit_interval(self.R_max, "R_max")))
        object.__setattr__(self, "alpha_s", _round(_alpha(self.alpha_s, "alpha_s")))
        if self.filter == "action":
            if self.gamma is None:
                raise ValueError("filter 'action' needs gamma")
            object.__setattr__(self, "gamma", _round(check_open_unit_interval(self.gamma, "gamma")))
        elif self.gamma is not None:
            raise ValueError("only the action filter takes gamma")

    @property
    def key(self) -> str:
        """A stable identifier, e.g. ``"action R=0.35 R_max=0.7 alpha=5 gamma=0.2"``."""
        parts = [self.filter, f"R={_fmt(self.R)}"]
        if self.R_max is not None:
            parts += [f"R_max={_fmt(self.R_max)}", f"alpha={_fmt(self.alpha_s or 0.0)}"]
        if self.gamma is not None:
            parts.append(f"gamma={_fmt(self.gamma)}")
        return " ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the fields)."""
        return asdict(self)


@dataclass(frozen=True)
class FilterGrid:
    """A product of assumed bounds and barrier weights.

    Attributes:
        R_max: Assumed degradation bounds in [0, 1].
        alpha_s: Barrier velocity weights in s, in ``(0, MAX_ALPHA_S]``.
    """

    R_max: tuple[float, ...]
    alpha_s: tuple[float, ...] = (5.0,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "R_max", _values(self.R_max, "filter_grid.R_max", check_unit_interval))
        object.__setattr__(self, "alpha_s", _values(self.alpha_s, "filter_grid.alpha_s", _alpha))

    def pairs(self) -> tuple[tuple[float, float], ...]:
        """``(R_max, alpha_s)`` pairs, R_max-major."""
        return tuple((r, a) for r in self.R_max for a in self.alpha_s)


@dataclass(frozen=True)
class PolicySpec:
    """Which policy the sweep flies.

    Attributes:
        kind: One of :data:`POLICY_KINDS`.
        checkpoint: PPO checkpoint path; ``None`` = the shipped nominal one.
        deterministic: Argmax actions (PPO); sampled otherwise.
        tanh: One of :data:`TANH_KINDS` (PPO kinds only; ``"fast"`` changes the logits by
            ~1e-5, as compiling the network does, so a near-tie arg-max may flip).
    """

    kind: str = "ppo"
    checkpoint: str | None = None
    deterministic: bool = True
    tanh: str = "exact"

    def __post_init__(self) -> None:
        check_choice(self.kind, "policy.kind", POLICY_KINDS)
        if self.checkpoint == "":
            object.__setattr__(self, "checkpoint", None)
        if self.checkpoint is not None and not isinstance(self.checkpoint, str):
            raise TypeError(f"policy.checkpoint must be a path string, got {self.checkpoint!r}")
        if self.checkpoint is not None and self.kind != "ppo":
            raise ValueError(f"policy.checkpoint is for kind 'ppo', not {self.kind!r}")
        if not isinstance(self.deterministic, bool):
            raise TypeError(f"policy.deterministic must be true/false, got {self.deterministic!r}")
        check_choice(self.tanh, "policy.tanh", TANH_KINDS)
        if self.tanh != "exact" and self.kind not in ("ppo", "ppo_untrained"):
            raise ValueError(f"policy.tanh is for the PPO kinds 'ppo' and 'ppo_untrained', not {self.kind!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain data; ``tanh`` only where it is not ``"exact"``, so every sweep defined
        before the field existed keeps its fingerprint (and its results files)."""
        data = asdict(self)
        if self.tanh == "exact":
            data.pop("tanh")
        return data


@dataclass(frozen=True)
class DegradationSpec:
    """The GNSS degradation applied to every configuration (see
    :class:`~uas_sep_env.filters.GNSSDegradationTransform`).

    Attributes:
        model: ``"deterministic"`` (adversarial, the paper's), ``"probabilistic"``, ``"uniform"``.
        adversary: ``"hide_danger"`` (paper) or ``"show_danger"``.
        kappa_pos_m: Position perturbation bound (m, in ``(0, MAX_KAPPA_POS_M]``).
        kappa_speed_mps: Speed perturbation bound (m/s, in ``(0, MAX_KAPPA_SPEED_MPS]``).
        alpha_s: Weight (s) with which the adversary ranks intruders by criticality; fixed
            across configurations so that equal ``R`` means equal degradation.
    """

    model: str = "deterministic"
    adversary: str = "hide_danger"
    kappa_pos_m: float = 60.0
    kappa_speed_mps: float = 2.0
    alpha_s: float = 5.0

    def __post_init__(self) -> None:
        check_choice(self.model, "degradation.model", _MODELS)
        check_choice(self.adversary, "degradation.adversary", _ADVERSARIES)
        for name, high, unit in (("kappa_pos_m", MAX_KAPPA_POS_M, "m"), ("kappa_speed_mps", MAX_KAPPA_SPEED_MPS, "m/s"),
                                 ("alpha_s", MAX_ALPHA_S, "s")):
            value = check_number(getattr(self, name), f"degradation.{name}", 0.0, high, unit, low_open=True)
            object.__setattr__(self, name, _round(value))


@dataclass(frozen=True)
class EnvSpec:
    """The environment every configuration flies.

    Attributes:
        scenario: Scenario file (``.toml``/``.json``); ``None`` = the default scenario.
        sensing_range_m: Remote ID range (m, in ``(0, MAX_SENSING_RANGE_M]``, 50 km).
        num_intruders: Intruder slots per observation (``1 .. MAX_NUM_INTRUDERS``, 64).
    """

    scenario: str | None = None
    sensing_range_m: float = 750.0
    num_intruders: int = 8

    def __post_init__(self) -> None:
        if self.scenario == "":
            object.__setattr__(self, "scenario", None)
        if self.scenario is not None and not isinstance(self.scenario, str):
            raise TypeError(f"env.scenario must be a path string, got {self.scenario!r}")
        object.__setattr__(self, "sensing_range_m", _round(check_number(
            self.sensing_range_m, "env.sensing_range_m", 0.0, MAX_SENSING_RANGE_M, "m", low_open=True)))
        object.__setattr__(self, "num_intruders",
                           check_int(self.num_intruders, "env.num_intruders", 1, MAX_NUM_INTRUDERS))


@dataclass(frozen=True)
class SweepDefinition:
    """A full sweep: the grid, the episodes, the policy and the environment.

    Attributes:
        name: Label (also in the results header and the default results file name
            ``results/<name>.jsonl``): 1 to :data:`MAX_NAME_LENGTH` characters from
            ``[A-Za-z0-9._-]``, not starting with a dot.
        R: Degradation intensities in [0, 1] (no duplicates).
        episodes: Episodes per configuration (>= 1).
        seed: Episode ``k`` flies the traffic of seed ``seed + k`` in every configuration
            (``seed + episodes - 1 <= MAX_SEED``).
        filters: Subset of :data:`FILTERS` (default :data:`PAPER_FILTERS`).
        filter_grid: ``(R_max, alpha_s)`` products for the two filters (at least one table
            when a filter other than ``"none"`` is swept).
        gamma: DT-CBF decay rate in (0, 1).
        solver: Worst-case solver, ``"paper"`` or ``"exact"``.
        policy, degradation, env: See :class:`PolicySpec`, :class:`DegradationSpec`,
            :class:`EnvSpec`.
    """

    name: str
    R: tuple[float, ...]
    episodes: int = 100
    seed: int = 0
    filters: tuple[str, ...] = PAPER_FILTERS
    filter_grid: tuple[FilterGrid, ...] = ()
    gamma: float = 0.2
    solver: str = "paper"
    policy: PolicySpec = field(default_factory=PolicySpec)
    degradation: DegradationSpec = field(default_factory=DegradationSpec)
    env: EnvSpec = field(default_factory=EnvSpec)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a string, got {type(self.name).__name__} {self.name!r}")
        if not (_NAME.fullmatch(self.name) and len(self.name) <= MAX_NAME_LENGTH):
            raise ValueError(f"name must be 1 to {MAX_NAME_LENGTH} characters from [A-Za-z0-9._-], not starting "
                             f"with a dot (it names the results file results/<name>.jsonl), got {self.name!r}")
        object.__setattr__(self, "R", _values(self.R, "R", check_unit_interval))
        object.__setattr__(self, "episodes", check_int(self.episodes, "episodes", 1))
        object.__setattr__(self, "seed", check_int(self.seed, "seed", 0, MAX_SEED))
        if isinstance(self.filters, str) or not isinstance(self.filters, list | tuple) or not self.filters:
            raise TypeError(f"filters must be a non-empty list, got {self.filters!r}")
        for f in self.filters:
            check_choice(f, "filters[]", FILTERS)
        if len(set(self.filters)) != len(self.filters):
            raise ValueError(f"filters lists a filter twice: {list(self.filters)}")
        object.__setattr__(self, "filters", tuple(self.filters))
        grids = tuple(self.filter_grid)
        for g in grids:
            if not isinstance(g, FilterGrid):
                raise TypeError(f"filter_grid entries must be FilterGrid, got {type(g).__name__}")
        object.__setattr__(self, "gamma", _round(check_open_unit_interval(self.gamma, "gamma")))
        check_choice(self.solver, "solver", _SOLVERS)
        if any(f != "none" for f in self.filters) and not grids:
            raise ValueError("filters 'observation'/'action'/'predictive' need at least one [[filter_grid]] table")
        object.__setattr__(self, "filter_grid", grids)
        for name, kind in (("policy", PolicySpec), ("degradation", DegradationSpec), ("env", EnvSpec)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"{name} must be a {kind.__name__}")
        self._check_plan_size()
        if self.seed + self.episodes - 1 > MAX_SEED:
            raise ValueError(f"seed + episodes - 1 = {self.seed + self.episodes - 1} exceeds 2**32 - 1, the "
                             "largest traffic seed (torch's CPU generator keeps 32 bits)")

    def _check_plan_size(self) -> None:
        """Refuse plans over :data:`MAX_PLAN_CONFIGURATIONS` / :data:`MAX_PLAN_EPISODES`,
        counted arithmetically before any configuration is built."""
        with_params = sum(f != "none" for f in self.filters)
        listed_pairs = sum(len(g.R_max) * len(g.alpha_s) for g in self.filter_grid) if with_params else 0
        if listed_pairs > MAX_PLAN_CONFIGURATIONS:
            raise ValueError(f"filter_grid lists {listed_pairs} (R_max, alpha_s) pairs; a sweep may have at most "
                             f"{MAX_PLAN_CONFIGURATIONS} configurations (MAX_PLAN_CONFIGURATIONS)")
        listed = len(self.R) * (("none" in self.filters) + with_params * listed_pairs)
        if listed > MAX_PLAN_CONFIGURATIONS:
            raise ValueError(f"the sweep lists {listed} configurations ({len(self.R)} R values x filter settings); "
                             f"at most {MAX_PLAN_CONFIGURATIONS} (MAX_PLAN_CONFIGURATIONS)")
        total = self.configuration_count * self.episodes
        if total > MAX_PLAN_EPISODES:
            raise ValueError(f"the sweep's plan is {self.configuration_count} configurations x {self.episodes} "
                             f"episodes = {total} episodes; at most {MAX_PLAN_EPISODES} (MAX_PLAN_EPISODES)")

    # ------------------------------------------------------------------ the grid
    def filter_parameters(self) -> tuple[tuple[float, float], ...]:
        """Union of the ``filter_grid`` products, first-seen order, each pair once."""
        out: dict[tuple[float, float], None] = {}
        for g in self.filter_grid:
            out.update(dict.fromkeys(g.pairs()))
        return tuple(out)

    @property
    def configuration_count(self) -> int:
        """Number of configurations, counted without building them."""
        with_params = sum(f != "none" for f in self.filters)
        pairs = len(self.filter_parameters()) if with_params else 0
        return len(self.R) * (("none" in self.filters) + with_params * pairs)

    def configurations(self) -> tuple[RunConfig, ...]:
        """Every configuration, filter-major, then parameters, then ``R`` (built once, cached)."""
        cached = self.__dict__.get("_configurations")
        if cached is not None:
            return cached  # type: ignore[no-any-return]
        out: list[RunConfig] = []
        for f in self.filters:
            if f == "none":
                out.extend(RunConfig("none", r) for r in self.R)
                continue
            gamma = self.gamma if f == "action" else None
            for r_max, alpha in self.filter_parameters():
                out.extend(RunConfig(f, r, r_max, alpha, gamma) for r in self.R)
        configs = tuple(out)
        object.__setattr__(self, "_configurations", configs)  # not a field: equality and repr ignore it
        return configs

    @property
    def total_episodes(self) -> int:
        """Configurations x episodes (arithmetic; nothing is built)."""
        return self.configuration_count * self.episodes

    # ------------------------------------------------------------------ plain data
    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable data (the inverse of :func:`sweep_from_dict`)."""
        return {
            "name": self.name,
            "episodes": self.episodes,
            "seed": self.seed,
            "R": list(self.R),
            "filters": list(self.filters),
            "gamma": self.gamma,
            "solver": self.solver,
            "filter_grid": [{"R_max": list(g.R_max), "alpha_s": list(g.alpha_s)} for g in self.filter_grid],
            "policy": self.policy.to_dict(),
            "degradation": asdict(self.degradation),
            "env": asdict(self.env),
        }

    def fingerprint(self, extra: dict[str, Any] | None = None) -> str:
        """SHA-256 of the canonical JSON of :meth:`to_dict` plus ``extra``.

        File paths (``policy.checkpoint``, ``env.scenario``) are left out: pass digests of
        their *contents* in ``extra`` (the runner does), so the same sweep run from another
        folder or machine matches, and a retrained checkpoint does not."""
        data = self.to_dict()
        data["policy"].pop("checkpoint")
        data["env"].pop("scenario")
        payload = {"sweep": data, "extra": extra or {}}
        text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def with_overrides(self, **changes: Any) -> SweepDefinition:
        """A copy with top-level fields replaced (validated again)."""
        data = self.to_dict()
        for key, value in changes.items():
            if key not in data:
                raise TypeError(f"unknown sweep field {key!r}; known: {sorted(data)}")
            data[key] = value
        return sweep_from_dict(data)


# ---------------------------------------------------------------------- loading
def _check_keys(data: Any, allowed: set[str], where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise TypeError(f"{where} must be a table/object, got {type(data).__name__}")
    unknown = set(data) - allowed
    if unknown:
        raise TypeError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    return data


def _range(data: Any, where: str) -> list[float]:
    """``{start, stop, step}`` (stop included when on the grid) -> values."""
    _check_keys(data, {"start", "stop", "step"}, where)
    missing = {"start", "stop", "step"} - set(data)
    if missing:
        raise ValueError(f"{where}: a range needs start, stop and step (missing {sorted(missing)})")
    start = check_unit_interval(data["start"], f"{where}.start")
    stop = check_unit_interval(data["stop"], f"{where}.stop")
    step = check_positive(data["step"], f"{where}.step")
    if stop < start:
        raise ValueError(f"{where}: stop {stop} < start {start}")
    span = (stop - start) / step  # sized before any value is built
    count = math.floor(span + 1e-9) + 1 if math.isfinite(span) else math.inf
    if count > MAX_PLAN_CONFIGURATIONS:
        shown = count if math.isfinite(count) else "more than 1e308"
        raise ValueError(f"{where}: {{start, stop, step}} expands to {shown} values; at most "
                         f"{MAX_PLAN_CONFIGURATIONS} (MAX_PLAN_CONFIGURATIONS)")
    return [_round(start + i * step) for i in range(int(count))]


def sweep_from_dict(data: dict[str, Any]) -> SweepDefinition:
    """Build and validate a :class:`SweepDefinition` from plain data (a parsed file).

    Raises:
        TypeError: unknown keys, or values of the wrong type.
        ValueError: values out of range, missing ``name``/``R``, duplicates.
    """
    top = {f.name for f in fields(SweepDefinition)}
    _check_keys(data, top, "sweep")
    for key in ("name", "R"):
        if key not in data:
            raise ValueError(f"sweep: missing required key {key!r}")
    kwargs = dict(data)
    if isinstance(kwargs["R"], dict):
        kwargs["R"] = _range(kwargs["R"], "R")
    grids = kwargs.get("filter_grid", [])
    if not isinstance(grids, list):
        raise TypeError(f"filter_grid must be a list of tables ([[filter_grid]]), got {grids!r}")
    parsed = []
    for i, g in enumerate(grids):
        _check_keys(g, {"R_max", "alpha_s"}, f"filter_grid[{i}]")
        if "R_max" not in g:
            raise ValueError(f"filter_grid[{i}]: missing required key 'R_max'")
        parsed.append(FilterGrid(**g))
    kwargs["filter_grid"] = tuple(parsed)
    for key, kind in (("policy", PolicySpec), ("degradation", DegradationSpec), ("env", EnvSpec)):
        if key in kwargs:
            allowed = {f.name for f in fields(kind)}
            kwargs[key] = kind(**_check_keys(kwargs[key], allowed, f"[{key}]"))
    if "filters" in kwargs and isinstance(kwargs["filters"], list):
        kwargs["filters"] = tuple(kwargs["filters"])
    return SweepDefinition(**kwargs)


def preset_path(name: str) -> Path:
    """Path of a shipped sweep file (:data:`PRESETS`)."""
    check_choice(name, "preset", PRESETS)
    return Path(str(resources.files("uas_sep_env.apps.experiments").joinpath("sweeps", f"{name}.toml")))


def load_sweep(source: str | Path) -> SweepDefinition:
    """Load a sweep from a preset name (``"paper"``, ``"quick"``) or a ``.toml``/``.json`` file.

    Relative ``policy.checkpoint`` and ``env.scenario`` paths are resolved against the
    file's folder.

    Raises:
        FileNotFoundError: no such file.
        TypeError / ValueError: unparsable file, unknown keys or values out of range, with
            the file name in the message.
    """
    path = preset_path(str(source)) if str(source) in PRESETS else Path(source)
    data = read_json_or_toml(path, "sweep")
    for section, key in (("policy", "checkpoint"), ("env", "scenario")):
        value = data.get(section, {}).get(key) if isinstance(data.get(section), dict) else None
        if isinstance(value, str) and value and not Path(value).is_absolute():
            data[section][key] = str((path.parent / value).resolve())
    try:
        return sweep_from_dict(data)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"{path}: {exc}") from exc
