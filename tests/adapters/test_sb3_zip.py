"""SB3 ``.zip`` models are read as data (issue 30): a crafted archive runs nothing through the
API, ``uas-sep evaluate`` or ``uas-sep benchmark``; malformed archives are one-line
ValueErrors; real SB3 models (per-aircraft PPO / DQN, joint MultiInputPolicy, other
activations) act exactly as SB3's own ``predict``; a short training run's ``.zip`` evaluates
through the CLI."""

from __future__ import annotations

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import DQN, PPO
from torch import nn

from uas_sep_env.adapters.sb3 import make_agent_vec_env, make_vec_env, save_model
from uas_sep_env.adapters.sb3_policy import SB3ActorPolicy, load_sb3_policy
from uas_sep_env.agent_observation import agent_rows
from uas_sep_env.apps.cli import main
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.scenario import Route, Scenario

SHORT = Scenario(name="short", routes=(Route("we", ((-500.0, 0.0), (500.0, 0.0)), 2),
                                       Route("sn", ((0.0, -500.0), (0.0, 500.0)), 2)),
                 spawn_window_s=40.0, min_spawn_spacing_m=150.0, time_limit_s=110)
SHORT_TOML = """name = "short"
spawn_window_s = 40
min_spawn_spacing_m = 150
time_limit_s = 110

[[routes]]
name = "we"
waypoints = [[-500, 0], [500, 0]]
flights = 2

[[routes]]
name = "sn"
waypoints = [[0, -500], [0, 500]]
flights = 2
"""
LAYOUT = ObservationLayout()


@pytest.fixture(autouse=True)
def one_thread():  # type: ignore[no-untyped-def]
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[PPO, Path]:
    """A per-aircraft PPO after a few thousand decisions of learning, saved by save_model."""
    torch.set_num_threads(1)
    env = make_agent_vec_env(2, seed=0, frame="ownship", scenario=SHORT)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=256, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=4 * env.num_envs * 64)
    return model, save_model(model, tmp_path_factory.mktemp("models") / "agent", env, training={"steps": 4})


def observations(rows: int = 3, steps: int = 60, seed: int = 4) -> list[dict[str, np.ndarray]]:
    """Physical-unit observations ``{"observation": (rows, N, F), "active": (rows, N)}`` of a
    degraded stack under random codes (many geometries, inactive slots included)."""
    from uas_sep_env.stages import make_threat

    env = make_agent_vec_env(rows, seed=seed, stages=(make_threat("adversarial", 0.5),), stagger=False,
                             scenario=SHORT)
    raw, _ = env.venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        raw, *_ = env.venv.step(rng.integers(0, 3, (rows, env.num_slots)))
        out.append({k: np.array(v) for k, v in raw.items()})
    return out


def assert_same_actions_as_predict(policy: SB3ActorPolicy, model, frame: str, scale) -> None:  # type: ignore[no-untyped-def]
    flying = 0
    for raw in observations():
        ours = policy.act(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
        rows = agent_rows(raw["observation"], LAYOUT, frame, scale).reshape(-1, LAYOUT.size)
        theirs, _ = model.predict(rows, deterministic=True)
        np.testing.assert_array_equal(ours.numpy().reshape(-1), theirs)
        flying += int(raw["active"].sum())
    assert flying > 50


# ---------------------------------------------------------------------- real models act alike
def test_a_saved_per_aircraft_ppo_acts_as_sb3_predict(trained: tuple[PPO, Path]) -> None:
    model, path = trained
    policy = load_sb3_policy(path, LAYOUT)
    assert isinstance(policy, SB3ActorPolicy) and policy.kind == "per_aircraft" and policy.frame == "ownship"
    assert_same_actions_as_predict(policy, model, "ownship", policy.scale)
    with zipfile.ZipFile(path) as archive:
        assert json.loads(archive.read("uas_sep_env.json"))["training"] == {"steps": 4}


def test_a_zip_saved_by_sb3_alone_needs_a_description_beside_it(trained: tuple[PPO, Path], tmp_path: Path) -> None:
    model, path = trained
    plain = tmp_path / "plain.zip"
    model.save(str(plain))  # SB3's own save: no uas_sep_env.json
    with pytest.raises(ValueError, match="without a description"):
        load_sb3_policy(plain, LAYOUT)
    with zipfile.ZipFile(path) as archive:
        plain.with_suffix(".json").write_text(archive.read("uas_sep_env.json").decode())
    policy = load_sb3_policy(plain, LAYOUT)
    assert_same_actions_as_predict(policy, model, "ownship", policy.scale)


def test_other_activations_are_read_from_plain_fields(tmp_path: Path) -> None:
    env = make_agent_vec_env(1, seed=0, scenario=SHORT)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=64, seed=1, device="cpu",
                policy_kwargs={"activation_fn": nn.ReLU, "net_arch": [32, 16]})
    model.learn(total_timesteps=64)
    path = tmp_path / "relu.zip"
    model.save(str(path))
    path.with_suffix(".json").write_text(json.dumps(env.description()))  # frame and scale only
    policy = load_sb3_policy(path, LAYOUT)
    assert policy.net.activation == "relu" and policy.net.sizes == [44, 32, 16]
    assert_same_actions_as_predict(policy, model, "world", env.scale)


def test_a_per_aircraft_dqn_acts_greedily_as_sb3(tmp_path: Path) -> None:
    env = make_agent_vec_env(1, seed=0, scenario=SHORT)
    model = DQN("MlpPolicy", env, learning_starts=32, buffer_size=1_000, train_freq=4, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    policy = load_sb3_policy(save_model(model, tmp_path / "dqn", env), LAYOUT)
    assert_same_actions_as_predict(policy, model, "world", env.scale)
    with pytest.raises(ValueError, match="greedily"):
        load_sb3_policy(tmp_path / "dqn.zip", LAYOUT, deterministic=False)


def test_a_joint_multi_input_model_acts_as_sb3_predict(tmp_path: Path) -> None:
    env = make_vec_env(2, seed=0, scale_observations=True, scenario=SHORT)
    model = PPO("MultiInputPolicy", env, n_steps=16, batch_size=32, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    path = tmp_path / "joint.zip"
    model.save(str(path))
    scale = env.get_attr("input_layout")[0].scale()
    path.with_suffix(".json").write_text(json.dumps({"algorithm": "PPO", "observation_scale": scale.tolist()}))
    policy = load_sb3_policy(path, LAYOUT)
    assert policy.kind == "joint"
    for raw in observations(rows=2, steps=30):
        ours = policy.act(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
        theirs, _ = model.predict({"observation": raw["observation"] / scale, "active": raw["active"]},
                                  deterministic=True)
        np.testing.assert_array_equal(ours.numpy(), theirs)


def test_trust_pickle_loads_with_sb3_and_acts_alike(trained: tuple[PPO, Path]) -> None:
    model, path = trained
    trusted = load_sb3_policy(path, LAYOUT, trust_pickle=True)
    safe = load_sb3_policy(path, LAYOUT)
    for raw in observations(steps=20):
        obs, active = torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool))
        np.testing.assert_array_equal(trusted.act(obs, active), safe.act(obs, active))


def test_sampling_is_seeded(trained: tuple[PPO, Path]) -> None:
    _, path = trained
    raw = observations(steps=20)[-1]
    obs, active = torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool))
    a, b = (load_sb3_policy(path, LAYOUT, deterministic=False, seed=3) for _ in range(2))
    np.testing.assert_array_equal(a.act(obs, active), b.act(obs, active))
    a.reset(seed=3)
    first = a.act(obs, active)
    a.reset(seed=3)
    np.testing.assert_array_equal(a.act(obs, active), first)


# ---------------------------------------------------------------------- crafted and broken archives
class Payload:
    """Pickles to a call that writes ``marker`` when unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def rewrite(source: Path, target: Path, **entries: bytes) -> Path:
    """A copy of ``source`` with some entries replaced (or added)."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for name in old.namelist():
            new.writestr(name, entries.pop(name, old.read(name)))
        for name, data in entries.items():
            new.writestr(name, data)
    return target


def crafted(source: Path, target: Path, marker: Path) -> Path:
    """``source`` whose ``data`` carries the payload under an extra key and under a key SB3
    always unpickles (``observation_space``)."""
    with zipfile.ZipFile(source) as archive:
        data = json.loads(archive.read("data"))
    encoded = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data["innocent_extra"] = {":type:": "<class 'dict'>", ":serialized:": encoded}
    data["observation_space"][":serialized:"] = encoded
    return rewrite(source, target, data=json.dumps(data).encode())


@pytest.fixture
def attack(trained: tuple[PPO, Path], tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "marker"
    return crafted(trained[1], tmp_path / "crafted.zip", marker), marker


def test_the_crafted_zip_is_live_for_sb3s_loader(attack: tuple[Path, Path]) -> None:
    path, marker = attack
    try:
        load_sb3_policy(path, LAYOUT, trust_pickle=True)  # SB3's loader: the payload runs
    except Exception:  # noqa: BLE001 - the payload replaced a space; SB3 may then fail
        pass
    assert marker.read_text() == "ran"


def test_the_crafted_zip_runs_nothing_through_the_api(attack: tuple[Path, Path]) -> None:
    path, marker = attack
    policy = load_sb3_policy(path, LAYOUT)
    raw = observations(steps=5)[-1]
    policy.act(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
    assert not marker.exists()


def test_the_crafted_zip_runs_nothing_through_evaluate_benchmark_and_render(
        attack: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path, marker = attack
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_TOML)
    assert main(["evaluate", "--policy", str(path), "--episodes", "2", "--scenario", str(scenario)]) == 0
    assert main(["benchmark", str(path), "--episodes", "1", "--num-envs", "4", "--scenario", str(scenario),
                 "--json", str(tmp_path / "bench.json")]) == 0
    pytest.importorskip("matplotlib")
    assert main(["render", "--policy", str(path), "--steps", "10", "--every", "5", "--no-mp4", "--scenario",
                 str(scenario), "--out", str(tmp_path / "episode.gif")]) == 0
    assert "nmac" in capsys.readouterr().out.lower()
    assert not marker.exists()


def test_a_pickled_object_in_policy_pth_is_refused(trained: tuple[PPO, Path], tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    buffer = io.BytesIO()
    torch.save({"action_net.weight": Payload(marker)}, buffer)
    path = rewrite(trained[1], tmp_path / "weights.zip", **{"policy.pth": buffer.getvalue()})
    with pytest.raises(ValueError, match="not a weights-only state dict"):
        load_sb3_policy(path, LAYOUT)
    assert not marker.exists()


def test_networks_that_need_unpickling_are_refused(tmp_path: Path) -> None:
    from stable_baselines3.common.torch_layers import FlattenExtractor

    class Extractor(FlattenExtractor):
        pass

    env = make_agent_vec_env(1, seed=0, scenario=SHORT)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, device="cpu",
                policy_kwargs={"features_extractor_class": Extractor})
    path = tmp_path / "custom.zip"
    model.save(str(path))
    path.with_suffix(".json").write_text(json.dumps(env.description()))
    with pytest.raises(ValueError, match="trust-pickle"):
        load_sb3_policy(path, LAYOUT)


def empty_zip(path: Path) -> Path:
    with zipfile.ZipFile(path, "w"):
        pass
    return path


@pytest.mark.parametrize("make, message", [
    (empty_zip, "empty zip"),
    (lambda p: p.write_bytes(np.random.default_rng(0).bytes(4096)) and p, "not a zip"),
    (lambda p: rewrite_only(p, {"data": b"{}"}), "no 'policy.pth'"),
    (lambda p: rewrite_only(p, {"data": b"not json", "policy.pth": b""}), "not JSON"),
    (lambda p: rewrite_only(p, {"data": b"{}", "policy.pth": b"garbage"}), "not a weights-only"),
])
def test_malformed_zips_are_one_line_value_errors(make, message: str, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                  capsys: pytest.CaptureFixture) -> None:
    path = make(tmp_path / "bad.zip")
    with pytest.raises(ValueError, match=message) as info:
        load_sb3_policy(path, LAYOUT)
    assert "\n" not in str(info.value)
    assert main(["evaluate", "--policy", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def rewrite_only(path: Path, entries: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return path


def test_a_foreign_network_is_refused(tmp_path: Path) -> None:
    buffer = io.BytesIO()
    torch.save({"actor.mu.weight": torch.zeros(2, 3)}, buffer)  # e.g. SAC
    path = rewrite_only(tmp_path / "sac.zip", {"data": b"{}", "policy.pth": buffer.getvalue()})
    with pytest.raises(ValueError, match="not an SB3 actor-critic"):
        load_sb3_policy(path, LAYOUT)


# ---------------------------------------------------------------------- the CI check of the recipe
def test_a_short_training_run_saves_a_zip_that_the_cli_evaluates(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    env = make_agent_vec_env(2, seed=1, scenario=SHORT)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=256, n_epochs=2, seed=1, device="cpu")
    model.learn(total_timesteps=5 * env.num_envs * 64)  # a few thousand decisions
    assert model.num_timesteps >= 2_560 and model._n_updates > 0
    path = save_model(model, tmp_path / "ppo", env)
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_TOML)
    out_json = tmp_path / "eval.json"
    assert main(["evaluate", "--policy", str(path), "--episodes", "3", "--scenario", str(scenario),
                 "--json", str(out_json)]) == 0
    summary = json.loads(out_json.read_text())["summary"]
    assert summary["completed_fraction"]["mean"] > 0


def test_the_leaderboard_model_loads_as_data() -> None:
    path = Path(__file__).resolve().parents[2] / "results" / "leaderboard" / "sb3_agent_ppo.zip"
    policy = load_sb3_policy(path, LAYOUT)
    assert policy.kind == "per_aircraft" and policy.frame == "world" and policy.net.activation == "tanh"
    with zipfile.ZipFile(path) as archive:
        training = json.loads(archive.read("uas_sep_env.json"))["training"]
    assert training["wall_time_s"] <= 25 * 60 + 5 and training["torch_threads"] == 1
    raw = observations(steps=10)[-1]
    codes = policy.act(torch.as_tensor(raw["observation"]), torch.as_tensor(raw["active"].astype(bool)))
    assert codes.shape == raw["active"].shape and set(codes.unique().tolist()) <= {0, 1, 2}
