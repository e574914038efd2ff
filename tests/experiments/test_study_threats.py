"""The ``threats`` and ``threats_filters`` studies (issues 11, 28): their definitions, and a
2-episode smoke of every threat model with each filter on a tiny airspace, through run_study
and the report writer."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from uas_sep_env.apps.experiments.studies import STUDIES
from uas_sep_env.apps.experiments.studies_threats import (
    THREAT_MODELS,
    THREAT_R,
    THREATS,
    THREATS_FILTERS,
    threats_filters_study,
    threats_study,
)
from uas_sep_env.apps.experiments.study import Study, StudyResultsError, read_study, run_study

TINY = str(Path(__file__).resolve().parent / "tiny_scenario.toml")

COMMITTED_FINGERPRINT = "584627525b0add6a4a8faa3bab04b6ae7933d8651a0e6810bb5c11f8e3bbfe97"
"""The fingerprint of results/study_threats.jsonl.gz (54 settings, issue 11)."""


def test_the_threats_study_is_the_committed_one() -> None:
    study = STUDIES["threats"].build()
    assert study.episodes == 100 and study.name == "threats"
    assert study.fingerprint() == COMMITTED_FINGERPRINT
    # nominal x 3 filters + 5 models x 3 R x 3 filters + heading-aware 2 x 3 R
    assert len(study.configs) == 3 + len(THREAT_MODELS) * len(THREAT_R) * 3 + 2 * len(THREAT_R)
    assert {c.stack.filter for c in study.configs} == {"none", "observation", "action"}
    assert {c.stack.R_max for c in study.configs} == {0.7}


def test_the_threats_filters_study_is_registered_and_complete() -> None:
    study = STUDIES["threats_filters"].build()
    assert study.episodes == 100 and study.seed == 0 and study.name == "threats_filters"
    assert len({c.label for c in study.configs}) == len(study.configs)
    # nominal x 3 filters + 5 models x 3 R x 3 filters + heading-aware predictive x 3 R
    assert len(study.configs) == 3 + len(THREAT_MODELS) * len(THREAT_R) * 3 + len(THREAT_R)
    assert {c.policy for c in study.configs} == {"ppo"}
    assert {c.scenario for c in study.configs} == {"urban_canyons"}
    assert {c.stack.threat for c in study.configs} == {None, *(m for m, _ in THREAT_MODELS.values())}
    certified = [c for c in study.configs if c.stack.filter == "certified"]
    assert len(certified) == 1 + len(THREAT_MODELS) * len(THREAT_R)
    assert all(c.stack.R_max == 1.0 and c.stack.filter_params == {"fallback": "nominal"} for c in certified)
    assert {c.stack.R_max for c in study.configs if c.stack.filter != "certified"} == {0.7}
    heading_aware = [c for c in study.configs if c.stack.bounds.kappa_heading_rad > 0]
    assert {c.tags["threat_model"] for c in heading_aware} == {"heading attack"}
    assert {c.stack.filter for c in heading_aware} == {"predictive"}


def test_both_studies_share_the_threat_settings_and_the_no_filter_rows() -> None:
    """Same threats, parameters and R: the unfiltered settings are the same stacks (paired)."""
    old = {c.label: c for c in threats_study().configs if c.stack.filter == "none"}
    new = {c.label: c for c in threats_filters_study().configs if c.stack.filter == "none"}
    assert old.keys() == new.keys()
    assert all(old[k].to_dict() == new[k].to_dict() for k in old)


def test_results_of_one_study_are_refused_by_the_other(tmp_path: Path) -> None:
    study = threats_study()
    path = tmp_path / "x.jsonl"
    path.write_text('{"config": "nominal, R=0, no filter", "episode": 0, "study_fingerprint": "'
                    + study.fingerprint() + '"}\n')
    assert read_study(path, study) == {}  # one episode of 100: incomplete, left out
    with pytest.raises(StudyResultsError, match="another study"):
        read_study(path, threats_filters_study())


@pytest.mark.parametrize(("suite", "filters"), [(THREATS, ("no filter", "observation", "CBF")),
                                                (THREATS_FILTERS, ("no filter", "predictive", "certified"))])
def test_two_episode_smoke_and_report(tmp_path: Path, suite, filters: tuple[str, ...]) -> None:
    """Every threat model at R = 1 with each filter (and the nominal row), 2 episodes on the
    tiny airspace: the study machinery runs them and writes <name>.md and fig_<name>.png."""
    picked = [dataclasses.replace(c, scenario=TINY) for c in suite.study().configs
              if c.tags["R"] in (0.0, 1.0) and c.tags["filter"] in filters]
    study = Study(suite.name, tuple(picked), episodes=2, num_envs=2)
    path = run_study(study, tmp_path / f"{suite.name}.jsonl", workers=1)
    results = read_study(path, study)
    assert set(results) == {c.label for c in picked}
    assert all(len(v) == 2 for v in results.values())
    out = STUDIES[suite.name].report(study, results, tmp_path / "report")
    assert [p.name for p in out] == [f"{suite.name}.md", f"fig_{suite.name}.png"]
    text = (tmp_path / "report" / f"{suite.name}.md").read_text()
    assert "spoofing" in text and "(not run)" not in text and "±" in text
    assert all(f"| {name} |" in text for name in filters)
    assert all(p.exists() for p in out)


def _records(counts: list[int]) -> list[dict]:
    return [{"episode": k, "nmac_count": c} for k, c in enumerate(counts)]


def test_target_table_judges_on_the_paired_interval() -> None:
    """Lower end > 0 is worse (not met); where unfiltered exceeds 1 only an interval below 0
    meets; a point estimate below 0 with an interval across 0 is not significant."""
    from uas_sep_env.apps.experiments.studies_threats import target_table

    study = threats_filters_study()
    picked = {c.label: c for c in study.configs
              if c.tags["threat_model"] in ("nominal", "spoofing") and c.tags["filter"] in ("no filter", "certified")}
    small = Study("threats_filters", tuple(picked.values()), episodes=10)
    zeros, ones, twos, threes = _records([0] * 10), _records([1] * 10), _records([2] * 10), _records([3] * 10)
    results = {
        "nominal, R=0, no filter": zeros, "nominal, R=0, certified": ones,          # worse
        "spoofing, R=0.3, no filter": ones, "spoofing, R=0.3, certified": ones,     # equal, unfiltered 1: met
        "spoofing, R=0.6, no filter": twos, "spoofing, R=0.6, certified": ones,     # better where needed: met
        "spoofing, R=1, no filter": threes,                                         # n.s. where better needed
        "spoofing, R=1, certified": _records([0, 6, 0, 6, 0, 6, 0, 6, 0, 5]),
    }
    text = target_table(small, results, "certified")
    assert "| nominal | 0 | 0.00 | +1.00 [+1.00, +1.00] | significantly worse | not worse | **not met** |" in text
    assert "| spoofing | 0.3 | 1.00 | +0.00 [+0.00, +0.00] | not significant | not worse | met |" in text
    assert "| spoofing | 0.6 | 2.00 | -1.00 [-1.00, -1.00] | significantly better | better | met |" in text
    row = [line for line in text.splitlines() if line.startswith("| spoofing | 1 |")][0]
    assert "| not significant | better | **not met** |" in row and "| -0.10 [" in row
    assert text.endswith("Target not met: met in 2 of 4 rows judged.")
    del results["spoofing, R=1, certified"]
    assert target_table(small, results, "certified").endswith("rows judged, 1 rows not run.")
