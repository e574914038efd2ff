"""``uas-sep evaluate`` and ``uas-sep train`` command lines."""

from __future__ import annotations

import json

from uas_sep_env.cli import build_parser, main


def test_evaluate_command(tiny_scenario, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(tiny_scenario.to_dict()))
    csv_path = tmp_path / "out.csv"
    rc = main(["evaluate", "--policy", "rule", "--episodes", "2", "--num-envs", "2",
               "--scenario", str(path), "--csv", str(csv_path)])
    assert rc == 0
    assert "nmac_count" in capsys.readouterr().out
    assert len(csv_path.read_text().splitlines()) == 3


def test_train_command_parses(tmp_path) -> None:  # type: ignore[no-untyped-def]
    args = build_parser().parse_args(["train", "--iterations", "2", "--num-envs", "4",
                                      "--out-dir", str(tmp_path), "--degradation-r", "0.5"])
    assert args.iterations == 2 and args.num_envs == 4 and args.degradation_r == 0.5
    assert args.func.__name__ == "_train"
