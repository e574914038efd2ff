"""The ``saferl`` study: its grid (the R axis x five settings, paired, registered policies)
and its report from a tiny run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from uas_sep_env.baselines.registry import policy_names

from uas_sep_env.apps.experiments.studies import STUDIES
from uas_sep_env.apps.experiments.studies_saferl import PAPER_SETTINGS, SAFERL_R, SAFERL_SETTINGS, saferl_study
from uas_sep_env.apps.experiments.study import Study, read_study, run_study
from uas_sep_env.stages.stack import NO_FILTER

TINY = str(Path(__file__).parent / "tiny_scenario.toml")


def test_grid() -> None:
    """The study flies the PPO-Lagrangian and robust settings; the nominal PPO's are the paper
    sweep's (read by the report)."""
    study = STUDIES["saferl"].build()
    assert study.name == "saferl" and study.episodes == 100
    assert len(study.configs) == (len(SAFERL_SETTINGS) - len(PAPER_SETTINGS)) * len(SAFERL_R) == 15
    assert SAFERL_R == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert {c.policy for c in study.configs} == {"ppo-lagrangian", "ppo-robust"} <= set(policy_names())
    for c in study.configs:
        R = c.tags["R"]
        assert c.stack.R == R and c.stack.threat == "adversarial"
        assert c.stack.filter == ("observation" if "filter" in c.tags["setting"] else NO_FILTER)
        assert c.stack.R_max == 0.7 and c.scenario is None


def test_report_from_a_tiny_run(tmp_path: Path) -> None:
    # The same settings on the tiny scenario, two R values, one episode; rule/hold stand in for
    # the checkpoints so the test needs none of them.
    full = saferl_study()
    stand_in = {"ppo-lagrangian": "hold", "ppo-robust": "rule"}
    configs = tuple(replace(c, policy=stand_in[c.policy], scenario=TINY)
                    for c in full.configs if c.tags["R"] in (0.0, 1.0))
    study = Study("saferl", configs, episodes=1, seed=0, num_envs=1)
    path = run_study(study, tmp_path / "r.jsonl", workers=1)
    out = STUDIES["saferl"].report(study, read_study(path, study), tmp_path / "report")
    table = (tmp_path / "report" / "saferl.md").read_text()
    assert [p.name for p in out] == ["saferl.md", "fig_saferl.png"] and out[1].stat().st_size > 0
    for name in SAFERL_SETTINGS:
        assert f"| {name} | 1 |" in table and f"| {name} | 0 |" in table
    assert "(not run)" in table                     # R = 0.25 etc. of the flown settings
    assert "| ppo | 1 | 24.00 ± nan |" in table     # episode 0 of the paper sweep at R = 1
    assert "episode cost" in table
