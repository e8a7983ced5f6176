"""collect on the twin: complete robot-session/1 folders with real video, policy and seeds recorded."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot.config import deep_merge
from robot.data.collect import collect
from robot.session import read_session
from tests.fixtures.params import fixture_params, fixture_root


def test_collect_two_sessions(tmp_path: Path) -> None:
    p = fixture_root(deep_merge(fixture_params(), {"collect": {
        "n_sessions": 2, "steps_per_session": 90, "degraded_sessions": [1], "workers": 1,
        "babbling": {"episode_steps": [30, 60]}}}))
    res = collect(p, tmp_path, progress=False)
    assert [r["session"] for r in res] == ["sim-000", "sim-001"]
    assert [r["degraded"] for r in res] == [False, True]
    for r in res:
        s = read_session(tmp_path / r["session"])
        assert s.complete and not s.warnings
        assert len(s.commands) == 90 and s.commands["step"].tolist() == list(range(90))
        assert s.feedback is not None and s.truth is not None and len(s.truth) == 90
        n_video = sum(1 for _ in s.iter_video())
        assert n_video == int((~s.frames["dropped"]).sum()) > 40  # ≈ 30 fps for 1.8 s
        assert np.all(np.diff(s.frames["t_ns"].to_numpy()) > 0)
        pol = s.meta["policy"]
        assert pol["name"] == "babbling" and pol["seed"] == [p.collect.seed, r["index"]]
        assert "beyond_bounds_steps" in pol["schedule"]
        assert s.meta["sim"]["session_index"] == r["index"]
        # host-receipt stamps: frames arrive after capture (latency) — never before their slot
        fps = s.meta["camera"]["fps"]
        slot = s.frames["frame_index"].to_numpy() * 1e9 / fps
        assert np.all(s.frames["t_ns"].to_numpy() >= slot)
    # the same seeds give the same commands
    again = collect(p.with_overrides({"collect.n_sessions": 1, "collect.degraded_sessions": []}),
                    tmp_path / "again", progress=False)
    a = read_session(tmp_path / "sim-000").commands
    b = read_session(tmp_path / "again" / again[0]["session"]).commands
    np.testing.assert_array_equal(a.filter(like="q_cmd").to_numpy(), b.filter(like="q_cmd").to_numpy())
