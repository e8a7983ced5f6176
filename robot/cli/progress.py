"""Progress bars at the bench (tqdm on stderr): elapsed / remaining, steps, current target or frame."""

from __future__ import annotations

import logging
import sys
from typing import Any

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm


def console_loggers() -> list[logging.Logger]:
    """Every logger that writes to the terminal itself (root, and libraries with their own handler: mlflow)."""
    named = [lg for lg in logging.Logger.manager.loggerDict.values() if isinstance(lg, logging.Logger)]
    return [lg for lg in [logging.getLogger(), *named]
            if any(isinstance(h, logging.StreamHandler) and getattr(h, "stream", None) in (sys.stderr, sys.stdout)
                   for h in lg.handlers)]


class StepBar:
    """A bar over control steps; :meth:`episode_step` is the evaluation's progress callback and
    :meth:`counting` wraps a bench so that each ``wait_next_step`` is one step (recording)."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        self.bar = tqdm(total=total, desc=desc, unit="step", file=sys.stderr, disable=not enabled,
                        dynamic_ncols=True, mininterval=0.5)
        self._where: Any = None

    def __enter__(self) -> StepBar:
        # log lines (MLflow's, alembic's, ours) go above the bar instead of into it
        self._logs = logging_redirect_tqdm(loggers=console_loggers())
        self._logs.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._logs.__exit__(*exc)
        self.bar.close()

    def episode_step(self, meta: dict[str, Any], k: int, steps: int) -> None:
        """One control step of an episode (``meta``: task, level, seed, target key)."""
        where = meta.get("key") or meta.get("task")
        if where != self._where:
            self._where = where
            self.bar.set_postfix_str(f"target {where}", refresh=False)
        self.bar.update(1)

    def counting(self, bench: Any) -> Any:
        return _CountingBench(bench, self)


class _CountingBench:
    """A bench whose ``wait_next_step`` also advances the bar (and shows the newest frame index)."""

    def __init__(self, bench: Any, bar: StepBar) -> None:
        self._bench, self._bar = bench, bar

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bench, name)

    def wait_next_step(self) -> int:
        t = self._bench.wait_next_step()
        f = self._bench.latest_frame()
        if f is not None:
            self._bar.bar.set_postfix_str(f"frame {f.frame_index}", refresh=False)
        self._bar.bar.update(1)
        return t
