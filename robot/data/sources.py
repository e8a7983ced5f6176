"""Where the pipeline's raw sessions come from (SPEC §5): ``collect.source: twin | bench``.

``twin``: the ``collect`` stage babbles on the digital twin into ``data/raw``. ``bench``: the
sessions ``robot record`` wrote into the DVC-tracked ``collect.bench_dir`` (default
``data/bench_sessions``) are validated (each must read as ``robot-session/1``) and mirrored into
``data/raw`` (hard links where the file system allows, else copies; the recordings themselves are
never modified), so ``calibrate``/``curate`` read one folder whatever the source and their DVC deps
stay true. ``data/raw/collect.json`` says which source and which sessions (with the bench each was
recorded on); the report puts that on the results page.

Twin-only stages (``twin_fidelity``, ``curate_validate``, the Jacobian audit) call
:func:`twin_only_skip` and write :func:`skipped_record` instead of numbers; the features split
calls :func:`require_splits` so that too few sessions is an error naming the numbers, never an
empty split that exits 0.
"""

from __future__ import annotations

import os
import shutil
import sys
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot.config import ParamsError
from robot.io import atomic_path, write_json_atomic
from robot.session import read_session

if TYPE_CHECKING:
    from robot.data.collect import CollectConfig
    from robot.params import Params

SOURCES = ("twin", "bench")
SKIPPED_PREFIX = "skipped: bench data"


class SourceError(RuntimeError):
    """The raw sessions cannot feed the pipeline (none found, unreadable, too few to split)."""


def check_source(source: str, name: str = "collect.source") -> str:
    if source not in SOURCES:
        raise ParamsError(f"{name}: one of {' | '.join(SOURCES)}, got {source!r}")
    return source


def session_folders(raw_dir: str | Path) -> list[Path]:
    """Session folders (holding session.json) directly under ``raw_dir``, sorted by name."""
    return sorted(p.parent for p in Path(raw_dir).glob("*/session.json"))


def _link_or_copy(src: str, dst: str) -> str:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
    return dst


def import_bench_sessions(bench_dir: str | Path, out_dir: str | Path) -> list[dict[str, Any]]:
    """Validate every session under ``bench_dir`` and mirror it into ``out_dir``; one record each.

    A folder that does not read as a session is an error naming it (the reader's message); an
    unclosed one (a crash) is kept with its warnings, as curation keeps it.
    """
    bench_dir, out_dir = Path(bench_dir), Path(out_dir)
    folders = session_folders(bench_dir)
    if not folders:
        raise SourceError(f"collect.source is bench but {bench_dir} holds no session (*/session.json): record "
                          "some with `robot record` (docs/bench.md), or set collect.source: twin")
    records = []
    for f in folders:
        try:
            s = read_session(f)
        except Exception as e:  # the reader names the file and the row
            raise SourceError(f"{f}: not a readable robot-session/1 session: {e}") from e
        bench = s.meta.get("bench") or {}
        records.append({
            "session": s.id, "folder": f.name, "recorded_on": str(s.meta.get("source")),
            "firmware": bench.get("firmware") if isinstance(bench, dict) else None,
            "created": s.meta.get("created"), "complete": bool(s.complete),
            "counts": {"frames": int(len(s.frames)), "commands": int(len(s.commands))},  # as the twin's records
            "warnings": list(s.warnings),
        })
        shutil.copytree(f, out_dir / f.name, copy_function=_link_or_copy, dirs_exist_ok=False)
    return records


def twin_only_skip(cfg: CollectConfig, stage: str, why: str) -> str | None:
    """The skip message of a twin-only stage on bench data (``cfg.source``; ``why``: what it needs of the
    twin), else None."""
    if cfg.source == "twin":
        return None
    return f"{SKIPPED_PREFIX} (collect.source: bench): {stage} {why}"


def skipped_record(message: str) -> dict[str, Any]:
    """What a skipped stage writes into its metrics file (DVC needs its outs; the report reads the reason)."""
    return {"skipped": message}


def skip_twin_only(p: Params, stage: str, why: str, metrics: str | Path,
                   figure: tuple[str, str | Path] | None = None) -> bool:
    """On bench data (``p.collect.source``), write a twin-only stage's outs as skipped and say why on stderr;
    True when skipped.

    ``why``: what the stage needs of the twin (:func:`twin_only_skip`); ``metrics`` gets
    :func:`skipped_record`, ``figure`` (title, path), if the stage draws one, :func:`skipped_figure`.
    """
    skip = twin_only_skip(p.collect, stage, why)
    if not skip:
        return False
    write_json_atomic(metrics, skipped_record(skip))
    if figure is not None:
        skipped_figure(figure[0], skip, figure[1])
    print(f"{stage}: {skip}", file=sys.stderr)
    return True


def skipped_reason(metrics: Any) -> str | None:
    """The reason a metrics file was written by a skipped stage, else None."""
    if isinstance(metrics, dict) and isinstance(metrics.get("skipped"), str):
        return metrics["skipped"]
    return None


def require_splits(summary: dict[str, Any], splits: tuple[str, ...] | list[str]) -> None:
    """Every split of the features summary has transitions, else an error naming the numbers."""
    transitions = summary.get("transitions") or {}
    empty = [s for s in splits if int(transitions.get(s, 0)) == 0]
    if not empty:
        return
    per = summary.get("split_of_session") or {}
    counts = {s: sum(v == s for v in per.values()) for s in splits}
    raise SourceError(
        f"features: {len(per)} session(s) give an empty {'/'.join(empty)} split "
        f"(sessions per split: {', '.join(f'{s} {counts[s]}' for s in splits)}; transitions: "
        f"{', '.join(f'{s} {int(transitions.get(s, 0))}' for s in splits)}). A train/val/test split by session "
        "needs at least 3 sessions with usable transitions: record more (`robot record`), or pin ids with "
        "features.val_sessions / features.test_sessions")


def skipped_figure(title: str, message: str, path: str | Path) -> Path:
    """A small PNG that says why a twin-only stage drew nothing (its declared DVC out must exist)."""
    import matplotlib  # matplotlib: loaded only when a skipped stage draws its figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the Agg backend is chosen

    path = Path(path)
    fig = plt.figure(figsize=(5.0, 1.2))
    fig.text(0.5, 0.7, f"{title}: not generated", ha="center", va="center", fontweight="bold")
    fig.text(0.5, 0.32, "\n".join(textwrap.wrap(message, 80)), ha="center", va="center", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
