"""The threat-and-filter flags of ``uas-sep evaluate``, ``trace`` and ``render``, and the
:class:`~uas_sep_env.stages.stack.StageStack` they describe.

A flag that would have no effect in the combination given is an error naming what it needs
(``--threat`` without ``--degradation-r``, ``--r-max`` without ``--filter``, ``--gamma`` with a
filter that has no gamma, ...), so a command never runs a setting other than the one asked for.
Filter names are checked against the filters alone (a threat name or a misspelling lists the
filters), and a list written with ``,`` or spaces is told that stacks are joined with ``+``.
"""

from __future__ import annotations

import argparse
import inspect
from typing import Any

from uas_sep_env.stages import stage_class, stage_names
from uas_sep_env.stages.safety.certified import FALLBACKS
from uas_sep_env.stages.stack import FILTER_JOIN, NO_FILTER, StageStack, split_filter

__all__ = ["add_stack_arguments", "stack_from_args", "filter_names", "check_filter_name", "STACK_DEFAULTS"]

STACK_DEFAULTS: dict[str, Any] = {"threat": "adversarial", "r_max": 0.7, "alpha": 5.0, "gamma": 0.2,
                                  "solver": "paper"}
"""The value each stack flag takes when it is not given (and has an effect)."""

_FILTER_FLAGS = {"r_max": ("--r-max", "R_max"), "alpha": ("--alpha", "alpha_s"), "gamma": ("--gamma", "gamma"),
                 "solver": ("--solver", "solver"), "fallback": ("--fallback", "fallback")}
"""Flag attribute -> (flag, the filter constructor parameter it sets); a flag without a
:data:`STACK_DEFAULTS` entry leaves the filter's own default where it is not given."""


def filter_names() -> tuple[str, ...]:
    """``"none"`` and every registered observation and action filter, in registration order."""
    return (NO_FILTER, *stage_names("observation_filter"), *stage_names("action_filter"))


def add_stack_arguments(parser: argparse.ArgumentParser, float_arg) -> None:  # type: ignore[no-untyped-def]
    """The threat-and-filter flags shared by ``evaluate``, ``trace`` and ``render``."""
    parser.add_argument("--threat",
                        help=f"threat model (registered: {', '.join(stage_names('threat'))}; default adversarial); "
                             "needs --degradation-r")
    parser.add_argument("--degradation-r", dest="degradation_r", type=float_arg(0.0, 1.0),
                        help="GNSS degradation intensity R in [0, 1] (default: nominal observations)")
    parser.add_argument("--degradation-model", dest="degradation_model", help=argparse.SUPPRESS)
    parser.add_argument("--filter", default=NO_FILTER,
                        help=f"runtime safety filter (registered: {', '.join(filter_names())}; default none); join "
                             "an observation and an action filter with '+', e.g. observation+predictive. One name "
                             "per filter: the old name 'cbf' is refused (it is 'action')")
    parser.add_argument("--r-max", dest="r_max", type=float_arg(0.0, 1.0),
                        help="the filter's assumed degradation bound R_max (default 0.7); needs --filter")
    parser.add_argument("--alpha", type=float_arg(0.0, 3600.0, low_open=True),
                        help="barrier weight alpha in s (default 5); needs --filter")
    parser.add_argument("--gamma", type=float_arg(0.0, 1.0, low_open=True),
                        help="DT-CBF decay rate gamma in (0, 1) (default 0.2); needs an action filter that has "
                             "one (--filter action)")
    parser.add_argument("--solver", choices=("paper", "exact"),
                        help="worst-case solver of the filters (default paper); needs --filter")
    parser.add_argument("--fallback", choices=FALLBACKS,
                        help="what an action filter applies where no code passes: the policy's code, the "
                             "largest slack's, or (certified filter only) the predictive filter's choice; "
                             "default: the filter's own (predictive least_violating, certified nominal); needs "
                             "--filter predictive or certified")


def check_filter_name(text: str, flag: str = "--filter") -> tuple[str, ...]:
    """The filter names of ``text`` (``()`` for ``"none"``), checked against the filters only.

    Raises:
        ValueError: a name that is not a registered filter (the message lists the filters and,
            for a threat model or a list joined with ``,`` / spaces, says what to write).
    """
    choices = ", ".join(filter_names())
    compact = FILTER_JOIN.join(p.strip() for p in text.strip().split(FILTER_JOIN))
    for separator in (",", ";", " ", "/", "|", "&"):
        if separator in compact:
            joined = FILTER_JOIN.join(p for p in compact.replace(separator, " ").split() if p)
            raise ValueError(f"{flag} {text!r}: filters are joined with '+', e.g. {joined!r} (filters: {choices})")
    if text == NO_FILTER:
        return ()
    parts = tuple(p.strip() for p in text.split(FILTER_JOIN))
    for part in parts:
        if part in stage_names("threat"):
            raise ValueError(f"{flag} {part!r} is a threat model (give it to --threat); filters: {choices}")
        if part not in filter_names() or part == NO_FILTER:
            lower = part.lower()
            hint = (f" (did you mean {lower!r}?)" if lower in filter_names() else
                    " ('cbf' is now called 'action')" if lower == "cbf" else "")
            raise ValueError(f"{flag}: unknown filter {part!r}; choose one of {choices}{hint}")
    return split_filter(text)


def _accepts(names: tuple[str, ...], parameter: str) -> bool:
    return any(parameter in inspect.signature(stage_class(n).__init__).parameters for n in names)


def _check_combination(args: argparse.Namespace, names: tuple[str, ...]) -> None:
    """Refuse flags that the rest of the command line makes ineffective."""
    if args.degradation_model is not None:
        raise ValueError("--degradation-model was renamed --threat (deterministic is now adversarial, "
                         "probabilistic is contamination)")
    if args.threat is not None and args.degradation_r is None:
        raise ValueError(f"--threat {args.threat} needs --degradation-r R (the intensity); without it the "
                         "observations are nominal")
    for attribute, (flag, parameter) in _FILTER_FLAGS.items():
        value = getattr(args, attribute)
        if value is None:
            continue
        if not names:
            raise ValueError(f"{flag} {value} needs --filter (it sets a filter's {parameter}); without a filter "
                             "it has no effect")
        if not _accepts(names, parameter):
            takers = [n for n in filter_names()[1:] if _accepts((n,), parameter)]
            raise ValueError(f"{flag} has no effect with --filter {args.filter}: none of its filters has "
                             f"{parameter} (filters that do: {', '.join(takers)})")


def stack_from_args(args: argparse.Namespace) -> StageStack:
    """The :class:`StageStack` the flags describe.

    Raises:
        ValueError: an unknown threat or filter name (the message lists the choices), or a flag
            that has no effect with the others (see the module docstring).
    """
    names = check_filter_name(args.filter)
    _check_combination(args, names)
    threat = args.threat or STACK_DEFAULTS["threat"]
    if threat not in stage_names("threat"):
        raise ValueError(f"--threat: unknown threat model {threat!r}; choose one of {', '.join(stage_names('threat'))}")
    params: dict[str, Any] = {}
    for attribute, (_, parameter) in _FILTER_FLAGS.items():
        if attribute != "r_max" and _accepts(names, parameter):
            value = getattr(args, attribute)
            if value is None and attribute not in STACK_DEFAULTS:
                continue
            params[parameter] = STACK_DEFAULTS[attribute] if value is None else value
    r_max = STACK_DEFAULTS["r_max"] if args.r_max is None else args.r_max
    return StageStack(threat=threat if args.degradation_r is not None else None, R=args.degradation_r or 0.0,
                      filter=args.filter, R_max=r_max, filter_params=params)
