"""The ``uas-sep evaluate`` command: build the policy and transforms, run, print the summary."""

from __future__ import annotations

import argparse
import sys

import torch

from uas_sep_env.baselines import HoldSpeed, Policy, RandomPolicy, RuleBasedPolicy
from uas_sep_env.envs._build import make_airspace
from uas_sep_env.evaluation.evaluate import evaluate

__all__ = ["make_policy", "run_evaluate_command", "degradation_transform"]


def make_policy(kind: str, layout, checkpoint=None, sample: bool = False, seed: int = 0) -> Policy:  # type: ignore[no-untyped-def]
    """A policy by name: ``ppo`` (a checkpoint, default the shipped one), ``benchmarl`` (an
    export of :mod:`uas_sep_env.benchmarl`, default the shipped one), ``hold``, ``random`` or
    ``rule``."""
    if kind == "ppo":
        from uas_sep_env.baselines.ppo import PPOPolicy, load_shipped_policy

        if checkpoint is None:
            return load_shipped_policy(layout, deterministic=not sample, seed=seed)
        return PPOPolicy.load(checkpoint, layout=layout, deterministic=not sample, seed=seed)
    if kind == "benchmarl":
        from uas_sep_env.benchmarl import BenchMARLPolicy, load_shipped_policy

        if checkpoint is None:
            return load_shipped_policy(layout)
        return BenchMARLPolicy.load(checkpoint, layout=layout)
    if kind == "hold":
        return HoldSpeed()
    if kind == "random":
        return RandomPolicy(seed=seed)
    if kind == "rule":
        return RuleBasedPolicy(layout)
    raise ValueError(f"unknown policy {kind!r}; choose ppo, benchmarl, hold, random or rule")


def degradation_transform(r: float, model: str = "deterministic"):  # type: ignore[no-untyped-def]
    """A zero-arg factory of ``uas_sep_env.filters.GNSSDegradationTransform(R, model=...)``."""
    try:
        from uas_sep_env.filters import GNSSDegradationTransform  # type: ignore[attr-defined]
    except ImportError as exc:
        raise ImportError(
            "GNSS degradation needs uas_sep_env.filters.GNSSDegradationTransform, "
            "which this installation lacks"
        ) from exc
    return lambda: GNSSDegradationTransform(r, model=model)


def run_evaluate_command(args: argparse.Namespace) -> int:
    """Run ``uas-sep evaluate`` with parsed arguments; prints the summary to stdout."""
    torch.set_num_threads(args.threads)
    scenario = args.scenario
    layout = make_airspace(scenario, 1, 750.0, 8, None, "cpu").layout
    policy = make_policy(args.policy, layout, args.checkpoint, args.sample, args.seed)
    transforms = []
    if args.degradation_r is not None:
        transforms.append(degradation_transform(args.degradation_r, args.degradation_model))
    result = evaluate(
        policy,
        episodes=args.episodes,
        seed=args.seed,
        transforms=transforms,
        num_envs=args.num_envs,
        scenario=scenario,
    )
    sys.stdout.write(result.format_summary() + "\n")
    if args.csv is not None:
        result.to_csv(args.csv)
    return 0
