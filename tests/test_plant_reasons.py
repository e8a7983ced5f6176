"""The plant sweep's measured reasons (robot/studies/plant_reasons.py): counted from the paired runs."""

from __future__ import annotations

import json
import subprocess

import pytest

from robot.studies.plant_reasons import RUNS_FILE, add_reasons, paired_reason, reason_lines


def _runs(phy: list[tuple[float, str]], best: list[tuple[float, str]], level: str = "extreme") -> list[dict]:
    out = []
    for c, rows in (("PHY", phy), ("HYB", best)):
        out += [{"level": level, "controller": c, "key": f"{level}-s0-{i:03d}", "e_mean_mm": e, "outcome": o}
                for i, (e, o) in enumerate(rows)]
    return out


# the first sweep plant's Extreme runs (s1222 p0, rounded): PHY stalls on one target, HYBRID-SS on another
PHY = [(2.46, "converged"), (3.09, "converged"), (1.98, "converged"), (2.08, "converged"), (2.15, "converged"),
       (47.17, "stalled_elsewhere"), (1.50, "converged"), (0.50, "converged")]
HYB = [(0.80, "converged"), (3.04, "stalled_elsewhere"), (1.22, "converged"), (2.30, "converged"),
       (2.02, "converged"), (1.39, "converged"), (0.76, "converged"), (0.46, "converged")]


def test_eight_pairs_are_counted_and_said_too_few_for_holm_over_the_pairs():
    r = paired_reason(_runs(PHY, HYB), "HYB", "PHY", "extreme", n_tests=28, alpha=0.05)  # 8 controllers
    assert r["pairs"] == 8 and r["wins"] == 7 and r["phy_not_converged"] == 1 and r["best_not_converged"] == 1
    assert r["both_converged"] == 6 and r["wins_where_both_converge"] == 5
    assert r["phy_not_converged_share"] == pytest.approx(47.17 / sum(e for e, _ in PHY))
    both = [i for i in range(8) if i not in (1, 5)]
    assert r["ratio_where_both_converge"] == pytest.approx(sum(HYB[i][0] for i in both) / sum(PHY[i][0] for i in both))
    assert r["p_raw"] == pytest.approx(0.0546875)  # exact signed-rank, 7 of 8 negative differences
    assert r["min_p_holm"] == pytest.approx(28 * 2 / 2**8) and r["power_limited"] is True
    assert "cannot reach Holm p < 0.05" in r["text"] and "1 of PHY's 8 runs never converge" in r["text"]


def test_sixteen_pairs_can_reach_the_threshold():
    r = paired_reason(_runs(PHY * 2, HYB * 2), "HYB", "PHY", "extreme", n_tests=28, alpha=0.05)
    assert r["pairs"] == 16 and r["min_p_holm"] == pytest.approx(28 * 2 / 2**16) and r["power_limited"] is False
    assert "cannot reach" not in r["text"]


def test_other_levels_and_controllers_are_not_mixed_in():
    runs = _runs(PHY, HYB) + _runs([(9.0, "converged")] * 8, [(1.0, "converged")] * 8, level="easy")
    runs.append({"level": "extreme", "controller": "OTHER", "key": "extreme-s0-000", "e_mean_mm": 0.0,
                 "outcome": "converged"})
    assert paired_reason(runs, "HYB", "PHY", "extreme", 7, 0.05)["wins"] == 7
    assert paired_reason(runs, "HYB", "NOPE", "extreme", 7, 0.05)["pairs"] == 0


def _summary(commit: str | None, headroom: bool) -> dict:
    plant = {"name": "plants-s-p0", "status": "ok", "commit": commit, "phy": "PHY", "best_learned": "HYB",
             "verdict": "advantage fails" if headroom else "no headroom", "headroom": {"exists": headroom},
             "controllers": {c: {} for c in ("PHY", "HYB", "ORA")}}
    return {"criteria": {"alpha": 0.05}, "plants": [plant]}


def test_add_reasons_reads_the_runs_of_each_experiment_commit(tmp_path):
    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.email=t@e", "-c", "user.name=t", *args], cwd=tmp_path,
                              capture_output=True, text=True, check=True).stdout.strip()

    git("init", "-q")
    (tmp_path / RUNS_FILE).parent.mkdir(parents=True)
    (tmp_path / RUNS_FILE).write_text(json.dumps({"runs": _runs(PHY, HYB)}))
    git("add", "-A")
    git("commit", "-qm", "exp")
    s = add_reasons(tmp_path, _summary(git("rev-parse", "HEAD"), headroom=True))
    why = s["plants"][0]["why"]
    assert why["pairs"] == 8 and why["n_tests"] == 3 and why["min_p_holm"] == pytest.approx(3 * 2 / 256)  # 3 pairs
    lines = reason_lines(s)
    assert lines[0].startswith("Why, measured") and lines[-1].startswith("- plants-s-p0 (advantage fails): ")
    # no headroom: the verdict already says why; nothing is read
    assert "why" not in add_reasons(tmp_path, _summary("0" * 40, headroom=False))["plants"][0]
    assert reason_lines(_summary(None, headroom=False)) == []
    missing = add_reasons(tmp_path, _summary("f" * 40, headroom=True))  # a commit the repo does not have
    assert missing["plants"][0]["why"]["text"].endswith("not in the experiment's commit")
