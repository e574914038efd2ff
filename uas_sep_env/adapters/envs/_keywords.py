"""Unknown constructor keywords of the envs: one ``TypeError`` that says where the setting lives.

The envs are the nominal simulator; threat models and filters are wrappers (Gymnasium) or
transforms (TorchRL) around them. So ``gym.make("UASSep-v0", R=0.5)`` is told to wrap the env
in :class:`~uas_sep_env.wrappers.GNSSDegradation`, and ``R_max=`` / ``filter=`` to use
:class:`~uas_sep_env.wrappers.ObservationFilter` / :class:`~uas_sep_env.wrappers.CBFActionFilter`.
"""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["reject_unknown_keywords", "THREAT_KEYWORDS", "FILTER_KEYWORDS"]

THREAT_KEYWORDS: frozenset[str] = frozenset({
    "R", "r", "degradation_r", "degradation_R", "model", "threat", "degradation_model", "bounds",
    "kappa_pos_m", "kappa_speed_mps", "zones"})
"""Keywords that belong to a threat model (``GNSSDegradation``), not to the env."""

FILTER_KEYWORDS: frozenset[str] = frozenset({
    "R_max", "r_max", "filter", "safety_filter", "alpha", "alpha_s", "gamma", "solver", "horizon_s"})
"""Keywords that belong to a safety filter (``ObservationFilter`` / ``CBFActionFilter``)."""

_WHERE = {
    "gymnasium": ("uas_sep_env.wrappers.GNSSDegradation(gym.make('UASSep-v0'), R=0.5, model='adversarial')",
                  "uas_sep_env.wrappers.ObservationFilter(env, R_max=0.7) or "
                  "uas_sep_env.wrappers.CBFActionFilter(env, R_max=0.7)"),
    "vector": ("uas_sep_env.wrappers.vector.GNSSDegradation(envs, R=0.5, model='adversarial')",
               "uas_sep_env.wrappers.vector.ObservationFilter(envs, R_max=0.7) or "
               "uas_sep_env.wrappers.vector.CBFActionFilter(envs, R_max=0.7)"),
    "torchrl": ("TransformedEnv(env, uas_sep_env.filters.GNSSDegradationTransform(0.5))",
                "uas_sep_env.filters.ObservationFilterTransform(R_max=0.7) or "
                "CBFActionFilterTransform(R_max=0.7)"),
}


def reject_unknown_keywords(owner: Callable[..., Any], unknown: Mapping[str, Any], adapter: str) -> None:
    """Raise the ``TypeError`` for ``unknown`` keywords of ``owner`` (nothing if empty).

    Args:
        owner: The env class (its signature lists the accepted keywords).
        unknown: The keywords it does not take.
        adapter: ``"gymnasium"``, ``"vector"`` or ``"torchrl"`` -- which wrapper to point to.
    """
    if not unknown:
        return
    name = sorted(unknown)[0]
    threat, safety = _WHERE[adapter]
    accepted = [p for p in inspect.signature(owner.__init__).parameters if p not in ("self", "kwargs", "unknown")]
    label = getattr(owner, "__name__", str(owner))
    given = " (or give the stage to the env: stages=[make_threat(...), make_filter(...)])"
    if name in THREAT_KEYWORDS:
        hint = f"GNSS degradation is a wrapper, not an env argument: {threat}{given}"
    elif name in FILTER_KEYWORDS:
        hint = f"safety filters are wrappers, not env arguments: {safety}{given}"
    else:
        close = difflib.get_close_matches(name, accepted, n=1)
        hint = (f"did you mean {close[0]!r}? " if close else "") + f"{label} takes {', '.join(accepted)}"
    raise TypeError(f"{label} got an unexpected keyword argument {name!r}; {hint}")
