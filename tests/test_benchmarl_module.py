"""The BenchMARL module's parts that need no BenchMARL: it imports in the main environment, its
task config, its transforms under the installed torchrl, episode metrics and the exported
policy (plain torch). Runs in both the main and the BenchMARL venv; the BenchMARL experiments
are in ``tests/adapters/test_benchmarl.py``."""

from __future__ import annotations

import importlib.util
import math

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs
from uas_sep_env.baselines import HoldSpeed

import uas_sep_env.adapters.benchmarl as bm
from uas_sep_env import UASSepTorchEnv
from uas_sep_env.apps.evaluation import evaluate
from uas_sep_env.keys import ACTION_KEY, AGENT_INFO, CBF_OVERRIDDEN_KEY, OBSERVATION_KEY
from uas_sep_env.layout import ObservationLayout

HAS_BENCHMARL = importlib.util.find_spec("benchmarl") is not None


@pytest.mark.skipif(HAS_BENCHMARL, reason="BenchMARL is installed here; the guard is for environments without it")
def test_benchmarl_names_raise_a_clear_import_error() -> None:
    with pytest.raises(ImportError, match="tools/benchmarl_venv.sh"):
        bm.UASSepTask  # noqa: B018
    with pytest.raises(AttributeError):
        bm.no_such_name  # noqa: B018
    assert not set(bm.BENCHMARL_NAMES) & set(dir(bm))  # listed only where they can be got
    import inspect

    assert ("BenchMARLPolicy", bm.BenchMARLPolicy) in inspect.getmembers(bm)
    namespace: dict[str, object] = {}
    exec("from uas_sep_env.adapters.benchmarl import *", namespace)  # noqa: S102 - a star import needs no BenchMARL
    assert "BenchMARLPolicy" in namespace


def test_task_config_validation(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    config = bm.UASSepTaskConfig.from_dict({"scenario": tiny_scenario, "degradation_R": 0.5})
    assert config.to_dict()["scenario"] is tiny_scenario
    assert config.reward_fn() is None
    assert bm.UASSepTaskConfig(nmac_entry_penalty=30.0).reward_fn().nmac_entry_penalty == 30.0
    with pytest.raises(ValueError, match="unknown uas_sep task config keys"):
        bm.UASSepTaskConfig.from_dict({"degradation_r": 0.5})
    with pytest.raises(ValueError, match="needs R_max"):
        bm.UASSepTaskConfig(filter="action")
    with pytest.raises(ValueError, match="filter must be"):
        bm.UASSepTaskConfig(filter="cbf", R_max=0.5)
    with pytest.raises(ValueError, match="R_max is set"):
        bm.UASSepTaskConfig(R_max=0.5)
    with pytest.raises(ValueError, match="degradation_model"):
        bm.UASSepTaskConfig(degradation_R=0.5, degradation_model="nope")
    with pytest.raises(ValueError, match="max_steps"):
        bm.UASSepTaskConfig(max_steps=0)
    with pytest.raises(ValueError, match="nmac_entry_penalty"):
        bm.UASSepTaskConfig(nmac_entry_penalty=-1.0)


def _task_env(config: bm.UASSepTaskConfig, num_envs: int, seed: int, flatten: bool = True) -> TransformedEnv:
    env = bm.make_env(config, num_envs, seed)
    transforms = [bm.PerAircraftDone()] + ([bm.FlattenAgentInfo()] if flatten else [])
    transforms.append(bm.observation_scaling(bm.base_env(env).layout))
    return TransformedEnv(env, Compose(*transforms))


def _hold_then_accelerate(td):  # type: ignore[no-untyped-def]
    """A fixed policy that the CBF filter overrides now and then."""
    n = td.get(OBSERVATION_KEY).shape[-2]
    codes = torch.full(td.get(OBSERVATION_KEY).shape[:-1], 2, dtype=torch.long)
    codes[..., : n // 2] = 1
    td.set(ACTION_KEY, codes)
    return td


def test_task_transforms_keep_specs_and_stage_semantics(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    """Under the installed torchrl: specs check; done copies are observations (the env's done
    keys stay the root ones); flattening the CBF reports changes nothing the filter does."""
    config = bm.UASSepTaskConfig(scenario=tiny_scenario, degradation_R=0.5, filter="action", R_max=0.5)
    check_env_specs(_task_env(config, 2, seed=3))
    env = _task_env(config, 2, seed=3)
    assert sorted(env.done_keys) == ["done", "terminated", "truncated"]
    nested = _task_env(config, 2, seed=3, flatten=False)
    a = env.rollout(120, _hold_then_accelerate, break_when_any_done=False)
    b = nested.rollout(120, _hold_then_accelerate, break_when_any_done=False)
    info = a.get(("next", *AGENT_INFO))
    assert not any(isinstance(info.get(k), type(info)) for k in info.keys()), "nested groups left in info"
    overridden = a.get(("next", *AGENT_INFO, "cbf_overridden"))
    assert overridden.any(), "the CBF filter never acted: the test would prove nothing"
    assert torch.equal(overridden, b.get(("next", *CBF_OVERRIDDEN_KEY)))
    assert torch.equal(a.get(("next", *OBSERVATION_KEY)), b.get(("next", *OBSERVATION_KEY)))
    assert torch.equal(a.get(("next", "agents", "done")), a.get(("next", *AGENT_INFO, "done")))
    arrivals = a.get(("next", "agents", "done")) & ~a.get(("next", "done")).unsqueeze(-1)
    assert arrivals.any(), "no per-aircraft arrival before the episode's end"


def test_observation_scaling_divides_by_the_layout_scale(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    config = bm.UASSepTaskConfig(scenario=tiny_scenario)
    scaled = _task_env(config, 1, seed=0).rollout(50, _hold_then_accelerate)
    raw = UASSepTorchEnv(num_envs=1, scenario=tiny_scenario, seed=0).rollout(50, _hold_then_accelerate)
    scale = torch.as_tensor(bm.base_env(_task_env(config, 1, 0)).layout.scale())
    assert torch.allclose(scaled.get(OBSERVATION_KEY) * scale, raw.get(OBSERVATION_KEY), rtol=1e-5, atol=1e-3)


def test_episode_records_match_evaluate(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    env = UASSepTorchEnv(num_envs=3, scenario=tiny_scenario, seed=5)
    rollout = env.rollout(700, HoldSpeed().as_module(), break_when_any_done=False)
    first = [bm.episode_records(bm.cut_at_first_done(rollout[b]))[0] for b in range(3)]
    reference = evaluate(HoldSpeed(), episodes=3, seed=5, scenario=tiny_scenario, progress=False).episodes
    for mine, ref in zip(first, reference, strict=True):
        assert mine["nmac_count"] == ref.nmac_count
        assert mine["flights_completed"] == ref.flights_completed
        assert math.isclose(mine["mean_min_separation_m"], ref.mean_min_separation_m, rel_tol=1e-6)
        assert math.isclose(mine["mean_delay_s"], ref.mean_delay_s, rel_tol=1e-6, abs_tol=1e-6)
        assert mine["completed_fraction"] == 1.0 and mine["truncated"] == 0.0
    summary = bm.summarize_episodes(first)
    values = [r["nmac_count"] for r in first]
    mean = sum(values) / 3
    assert summary["nmac_count"][0] == pytest.approx(mean)
    assert summary["nmac_count"][1] == pytest.approx(
        math.sqrt(sum((v - mean) ** 2 for v in values) / 2 / 3))
    assert bm.episode_records(rollout[:, :10]) == []


def _random_policy(seed: int = 0) -> bm.BenchMARLPolicy:
    torch.manual_seed(seed)
    layout = ObservationLayout()
    net = bm.build_mlp([layout.size, 16, 16, 3], "Tanh")
    return bm.BenchMARLPolicy(net, torch.as_tensor(layout.scale()), layout, {"algorithm": "test"})


def test_exported_policy_round_trip(tmp_path, tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    policy = _random_policy()
    path = policy.save(tmp_path / "p.pt")
    payload = torch.load(path, weights_only=True)
    assert payload["kind"] == "benchmarl-shared-mlp-actor" and payload["sizes"] == [44, 16, 16, 3]
    loaded = bm.BenchMARLPolicy.load(path, layout=ObservationLayout())
    obs = torch.randn(4, 65, 44) * torch.as_tensor(ObservationLayout().scale())
    assert torch.equal(loaded.logits(obs), policy.logits(obs))
    assert torch.equal(loaded.logits(obs), policy.network(obs / policy.scale))
    assert loaded.name == "benchmarl-test"
    result = evaluate(loaded, episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    assert len(result.episodes) == 2


def test_exported_policy_rejects_bad_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    policy = _random_policy()
    path = policy.save(tmp_path / "p.pt")
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["0.weight"] = payload["state_dict"]["0.weight"] + 1.0
    torch.save(payload, tmp_path / "tampered.pt")
    with pytest.raises(bm.ExportError, match="digest"):
        bm.BenchMARLPolicy.load(tmp_path / "tampered.pt")
    with pytest.raises(bm.ExportError, match="layout"):
        bm.BenchMARLPolicy.load(path, layout=ObservationLayout(num_intruders=4))
    torch.save({"kind": "something else"}, tmp_path / "other.pt")
    with pytest.raises(bm.ExportError, match="not a uas-sep-env BenchMARL policy"):
        bm.BenchMARLPolicy.load(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError):
        bm.BenchMARLPolicy.load(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="scale"):
        bm.BenchMARLPolicy(policy.network, -torch.ones(44), ObservationLayout())


@pytest.mark.skipif(not bm.shipped_policy_path().is_file(), reason="no BenchMARL policy shipped yet")
def test_shipped_policy_loads_and_flies(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    policy = bm.load_shipped_policy(ObservationLayout())
    assert policy.metadata["algorithm"] in ("maskedippo", "maskedmappo")
    assert policy.metadata["versions"]["benchmarl"] == "1.5.2"
    result = evaluate(policy, episodes=2, seed=0, scenario=tiny_scenario, progress=False)
    assert all(e.completed_fraction == 1.0 for e in result.episodes)


def test_evaluate_command_flies_an_export(tmp_path, tiny_scenario, capsys) -> None:  # type: ignore[no-untyped-def]
    import json

    from uas_sep_env.apps.cli import main

    path = _random_policy().save(tmp_path / "p.pt")
    scenario = tmp_path / "tiny.json"
    scenario.write_text(json.dumps(tiny_scenario.to_dict()))
    rc = main(["evaluate", "--policy", "benchmarl", "--checkpoint", str(path), "--episodes", "2", "--num-envs", "2",
               "--scenario", str(scenario)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "policy benchmarl-test: 2 episodes" in out and "nmac_count" in out


def test_stage_parameters_are_checked_with_the_config() -> None:
    with pytest.raises(ValueError, match="R"):
        bm.UASSepTaskConfig(degradation_R=1.5)
    with pytest.raises(ValueError, match="R_max"):
        bm.UASSepTaskConfig(filter="observation", R_max=-0.1)
    stages = bm.UASSepTaskConfig(degradation_R=0.5, filter="observation", R_max=0.5).stage_transforms()
    assert [type(t).__name__ for t in stages] == ["GNSSDegradationTransform", "ObservationFilterTransform"]


# ---------------------------------------------------------------------------- ownship frame
def test_observation_frame_is_validated() -> None:
    with pytest.raises(ValueError, match="frame must be one of"):
        bm.UASSepTaskConfig(observation_frame="body")
    assert bm.UASSepTaskConfig().observation_frame == "world"


def test_ownship_task_rows_are_the_agent_observation_rows(tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    """The task's ownship option is agent_observation's map of the same rows (after a stage that
    widens the spec), inside the spec it declares; the world frame keeps the layout scaling."""
    from uas_sep_env.agent_observation import ObservationScale, agent_rows

    config = bm.UASSepTaskConfig(scenario=tiny_scenario, degradation_R=0.5, degradation_model="contamination",
                                 observation_frame="ownship")
    env = bm.make_env(config, 2, seed=3)
    transform = bm.observation_transform(config, env)
    assert isinstance(transform, bm.AgentObservation) and transform.frame == "ownship"
    framed = TransformedEnv(env, transform)
    check_env_specs(TransformedEnv(bm.make_env(config, 2, seed=3), bm.observation_transform(config, env)))
    rows = framed.rollout(120, _hold_then_accelerate, break_when_any_done=False).get(("next", *OBSERVATION_KEY))
    raw = bm.make_env(config, 2, seed=3).rollout(120, _hold_then_accelerate, break_when_any_done=False)
    layout = bm.base_env(env).layout
    expected = agent_rows(raw.get(("next", *OBSERVATION_KEY)), layout, "ownship", ObservationScale())
    assert torch.equal(rows, expected)
    assert not torch.equal(rows, raw.get(("next", *OBSERVATION_KEY)) / torch.as_tensor(layout.scale()))
    spec = framed.observation_spec[OBSERVATION_KEY]
    assert bool(spec.is_in(rows[:, -1])), "ownship rows outside the declared bounds"
    assert float(spec.space.high.max()) > 1.0, "the degradation's widened reach is lost"
    world = bm.observation_transform(bm.UASSepTaskConfig(scenario=tiny_scenario), env)
    assert type(world).__name__ == "ObservationNorm"
    unscaled = bm.UASSepTaskConfig(scenario=tiny_scenario, observation_frame="ownship", normalize_observation=False)
    assert torch.equal(bm.observation_transform(unscaled, env).divisors(), torch.ones(layout.size))


def _ownship_policy(seed: int = 0) -> bm.BenchMARLPolicy:
    from uas_sep_env.agent_observation import ObservationScale

    torch.manual_seed(seed)
    layout = ObservationLayout()
    net = bm.build_mlp([layout.size, 16, 3], "Tanh")
    scale = torch.as_tensor(ObservationScale().vector(layout, "ownship"))
    return bm.BenchMARLPolicy(net, scale, layout, {"algorithm": "test"}, frame="ownship")


def test_ownship_export_keeps_its_frame(tmp_path, tiny_scenario) -> None:  # type: ignore[no-untyped-def]
    from uas_sep_env.baselines.registry import make_policy

    from uas_sep_env.agent_observation import ObservationScale, agent_rows

    policy = _ownship_policy()
    path = policy.save(tmp_path / "p.pt")
    loaded = bm.BenchMARLPolicy.load(path)
    assert loaded.frame == "ownship"
    obs = torch.randn(3, 65, 44) * torch.as_tensor(ObservationLayout().scale())
    expected = policy.network(agent_rows(obs, ObservationLayout(), "ownship", ObservationScale()))
    assert torch.allclose(loaded.logits(obs), expected, atol=1e-6)
    world = bm.BenchMARLPolicy(policy.network, policy.scale, ObservationLayout())
    assert not torch.allclose(world.logits(obs), expected), "the frame changed nothing: the test proves nothing"
    payload = torch.load(path, weights_only=True)
    payload["frame"] = "world"
    torch.save(payload, tmp_path / "reframed.pt")
    with pytest.raises(bm.ExportError, match="digest"):
        bm.BenchMARLPolicy.load(tmp_path / "reframed.pt")
    by_path = make_policy(str(path), ObservationLayout())
    assert isinstance(by_path, bm.BenchMARLPolicy) and by_path.frame == "ownship"
    with pytest.raises(ValueError, match="arg-max only"):
        make_policy(str(path), ObservationLayout(), sample=True)
    assert len(evaluate(by_path, episodes=2, seed=0, scenario=tiny_scenario, progress=False).episodes) == 2


def test_format_1_exports_still_load_as_world_frame(tmp_path) -> None:  # type: ignore[no-untyped-def]
    policy = _random_policy()
    payload = policy.state()
    del payload["frame"]
    payload["format"] = 1
    torch.save(payload, tmp_path / "v1.pt")
    loaded = bm.BenchMARLPolicy.load(tmp_path / "v1.pt")
    assert loaded.frame == "world"
    obs = torch.randn(2, 65, 44)
    assert torch.equal(loaded.logits(obs), policy.logits(obs))
