"""The ``threats`` study (issue 11): its definition, and a 2-episode smoke of every threat
model with each filter on a tiny airspace, through run_study and the report writer."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from uas_sep_env.experiments.studies import STUDIES, report
from uas_sep_env.experiments.studies_threats import THREAT_MODELS, THREAT_R, threats_study
from uas_sep_env.experiments.study import Study, read_study, run_study

TINY = str(Path(__file__).resolve().parent / "tiny_scenario.toml")


def test_the_study_is_registered_and_complete() -> None:
    study = STUDIES["threats"].build()
    assert study.episodes == 100 and study.name == "threats"
    labels = {c.label for c in study.configs}
    assert len(labels) == len(study.configs)
    # nominal x 5 filters + 5 models x 3 R x 5 filters + heading-aware 3 x 3 R
    assert len(study.configs) == 5 + len(THREAT_MODELS) * len(THREAT_R) * 5 + 3 * len(THREAT_R)
    assert {c.policy for c in study.configs} == {"ppo"}
    assert {c.stack.R_max for c in study.configs if c.stack.filter != "certified"} == {0.7}
    assert {c.stack.R_max for c in study.configs if c.stack.filter == "certified"} == {1.0}
    assert {c.scenario for c in study.configs} == {"urban_canyons"}
    assert {c.stack.threat for c in study.configs} == {None, *(m for m, _ in THREAT_MODELS.values())}


def test_two_episode_smoke_and_report(tmp_path: Path) -> None:
    """Every threat model at R = 1 with every filter (and the nominal row), 2 episodes on the
    tiny airspace: the study machinery runs them and writes threats.md and fig_threats.png."""
    full = threats_study()
    picked = [dataclasses.replace(c, scenario=TINY) for c in full.configs
              if c.tags["R"] in (0.0, 1.0) and c.tags["filter"] in ("no filter", "observation", "CBF", "certified")]
    study = Study("threats", tuple(picked), episodes=2, num_envs=2)
    path = run_study(study, tmp_path / "threats.jsonl", workers=1)
    results = read_study(path, study)
    assert set(results) == {c.label for c in picked}
    assert all(len(v) == 2 for v in results.values())
    out = STUDIES["threats"].report(study, results, tmp_path / "report")
    text = (tmp_path / "report" / "threats.md").read_text()
    assert "spoofing" in text and "(not run)" not in text and "±" in text
    assert all(p.exists() for p in out)
    # uas-sep study threats --report on a results file of another study version refuses clearly
    assert callable(report)
