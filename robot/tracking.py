"""MLflow runs for every stage: one helper, one set of tags, one store.

Store: ``MLFLOW_TRACKING_URI`` when set (a team server), else an absolute
``sqlite:///<repo root>/mlflow.db`` with artifacts in ``<repo root>/mlartifacts``. The
root is ``DVC_ROOT`` when DVC sets it, so queued experiments that run in temporary copies
still log to the parent repo. A fresh SQLite store is created once under a file lock:
concurrent first use corrupts it (FACTS). Tags on every run: stage, git commit and dirty
flag, params hash, input data hashes, DVC experiment name, and a pipeline-run id that groups
the stage runs of one ``dvc repro``. A run restored from DVC's run cache logs nothing, so
each stage writes its run id into its outputs (:func:`run_record`).

mlflow is imported inside the functions that use it: it is slow to import, and every stage
imports this module, also those run with ``--no-mlflow`` (``report.log_mlflow: false``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import os
import subprocess
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot.config import ParamsError, git_commit, load_section, repo_root, workdir_root
from robot.io import write_json_atomic  # noqa: F401  (re-exported for stages)
from robot.pipeline import load_dvc_yaml, select_sections, stage_sections

if TYPE_CHECKING:
    from robot.params import Params

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "true")


@dataclasses.dataclass(frozen=True)
class MlflowConfig:
    """``tracking:`` of params.yaml: the MLflow experiment every stage logs to."""

    experiment: str

    def validate(self, name: str = "tracking") -> None:
        if not self.experiment:
            raise ParamsError(f"{name}.experiment: a non-empty experiment name")


def mlflow_config(params: dict[str, Any]) -> MlflowConfig:
    """The ``tracking:`` section's loader (robot.params.LOADERS); the library reads ``p.tracking``."""
    return load_section(MlflowConfig, "tracking", params)


_HASH_CHUNK = 1 << 20


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


def artifact_root() -> str:
    return (repo_root() / "mlartifacts").as_uri()


def ensure_store() -> str:
    """Point MLflow at the store and create it once, serially, if it is a fresh SQLite file."""
    import mlflow  # mlflow: heavy, lazy (module docstring)

    uri = tracking_uri()
    mlflow.set_tracking_uri(uri)
    if uri.startswith("sqlite:///"):
        db = Path(uri.removeprefix("sqlite:///"))
        db.parent.mkdir(parents=True, exist_ok=True)
        with open(db.with_suffix(".db.lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                from mlflow.tracking import MlflowClient  # mlflow: heavy, lazy (module docstring)

                MlflowClient(uri).search_experiments(max_results=1)  # runs migrations if new
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    return uri


def get_or_create_experiment(name: str) -> str:
    import mlflow  # mlflow: heavy, lazy (module docstring)

    exp = mlflow.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    kwargs: dict[str, Any] = {}
    # Not "unless MLFLOW_TRACKING_URI is set": mlflow.set_tracking_uri (ensure_store) sets that
    # variable itself. A SQLite store serves no artifacts, and its default, ./mlruns relative to
    # the cwd, would put them inside a queued experiment's temporary copy, deleted afterwards.
    if tracking_uri().startswith("sqlite:///"):
        kwargs["artifact_location"] = artifact_root() + f"/{name}"
    try:
        return mlflow.create_experiment(name, **kwargs)
    except Exception:  # another worker created it first
        exp = mlflow.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def hash_path(path: str | Path) -> str:
    """md5 of a file, or of a folder's sorted (relative path, file md5) list."""
    path = Path(path)
    h = hashlib.md5()
    if path.is_dir():
        for p in sorted(q for q in path.rglob("*") if q.is_file()):
            h.update(str(p.relative_to(path)).encode())
            h.update(hash_path(p).encode())
    elif path.is_file():
        with open(path, "rb") as f:
            while chunk := f.read(_HASH_CHUNK):
                h.update(chunk)
    else:
        return "missing"
    return h.hexdigest()


def params_hash(sections: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(sections, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _proc_start(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return "0"


def pipeline_run_id() -> str:
    """Id shared by the stage runs of one ``dvc repro``: ROBOT_PIPELINE_RUN, else the dvc process.

    DVC starts each stage as a child (via a shell) of one dvc process; its pid and start time
    identify that invocation. Outside DVC each process is its own pipeline run.
    """
    if os.environ.get("ROBOT_PIPELINE_RUN"):
        return os.environ["ROBOT_PIPELINE_RUN"]
    pid = os.getpid()
    for _ in range(6):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd = Path(f"/proc/{ppid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            break
        if "dvc" in Path(cmd.split(" ")[0]).name or " dvc " in f" {cmd} " or "/dvc " in cmd:
            return hashlib.sha1(f"{ppid}-{_proc_start(ppid)}".encode()).hexdigest()[:12]
        if ppid <= 1:
            break
        pid = ppid
    return hashlib.sha1(f"{os.getpid()}-{_proc_start(os.getpid())}".encode()).hexdigest()[:12]


def _dvc_outputs(root: Path) -> list[str]:
    """Paths the pipeline writes (every stage's outs/metrics/plots, cut at a ``${`` template)."""
    try:
        dvc = load_dvc_yaml(root)
    except OSError:
        return []
    paths = ["dvc.lock"]
    for st in (dvc.get("stages") or {}).values():
        for key in ("outs", "metrics", "plots"):
            for o in st.get(key) or []:
                p = o if isinstance(o, str) else next(iter(o))
                paths.append(p.split("${", 1)[0])
    return paths


def code_or_params_dirty(root: Path | None = None) -> bool:
    """True when tracked files other than the pipeline's own outputs differ from the commit.

    Stages rewrite git-tracked results (cache: false reports) and DVC deletes them before a
    rerun: those do not make the code or params differ from the commit, so they are ignored.
    """
    root = root or workdir_root()
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "-z"], cwd=root,
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return False
    changed = [e[3:] for e in out.split("\0") if len(e) > 3]
    outs = _dvc_outputs(root)
    return any(not any(c == o or (o.endswith("/") and c.startswith(o)) or c.startswith(o.rstrip("/") + "/")
                       for o in outs if o) for c in changed)


def in_pipeline() -> bool:
    """Running as a DVC stage (or under an explicit ROBOT_PIPELINE_RUN): stage runs get a parent."""
    return bool(os.environ.get("DVC_STAGE") or os.environ.get("ROBOT_PIPELINE_RUN"))


def _parent_run(exp_id: str, prun: str, tags: dict[str, str]) -> str:
    """The run id of this ``dvc repro``'s parent run, created (under a lock) by its first stage."""
    from mlflow.tracking import MlflowClient  # mlflow: heavy, lazy (module docstring)

    client = MlflowClient(tracking_uri())
    flt = f"tags.pipeline_run = '{prun}' and tags.pipeline_parent = 'true'"
    lock_path = repo_root() / "mlflow.db.lock"  # the store's lock file, git-ignored
    with open(lock_path, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            found = client.search_runs([exp_id], flt, max_results=1)
            if found:
                run_id = found[0].info.run_id
                client.update_run(run_id, status="RUNNING")
                return run_id
            name = f"pipeline-{tags['dvc_exp']}" if tags.get("dvc_exp") else f"pipeline-{prun}"
            run = client.create_run(exp_id, run_name=name, tags={**tags, "pipeline_parent": "true",
                                                                 "stage": "pipeline"})
            return run.info.run_id
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _run_tags(root: Path, dvc_stage: str, p: Params, chosen: dict[str, Any], prun: str,
              inputs: Iterable[str | Path], nested_tags: dict[str, str] | None) -> dict[str, str]:
    """The tags of a stage's run (see :func:`stage_run`): stage, commit, dirty flag, params and input hashes."""
    sha, _ = git_commit(root)
    tags = {
        "stage": dvc_stage.split("@", 1)[0],
        "dvc_stage": dvc_stage,
        "git_dirty": str(code_or_params_dirty(root)).lower(),
        "params_hash": params_hash(chosen),
        "pipeline_run": prun,
        "dvc_exp": os.environ.get("DVC_EXP_NAME", ""),
        "profile": str(p.profile),
        "mlflow.source.git.commit": sha,
        # where the data came from and where it is evaluated (SPEC §5), on every run
        "data_source": str(p.collect.source),
        "evaluate_bench": str(p.evaluate.bench),
    }
    for path in inputs:
        tags[f"input.{Path(path).as_posix()}"] = hash_path(root / path)
    tags.update(nested_tags or {})
    return tags


def _declared_sections(dvc_stage: str, root: Path, sections: Iterable[str] | None) -> list[str]:
    """The params sections of a run: dvc.yaml's list for a dvc.yaml stage, else ``sections``.

    dvc.yaml of the checkout; outside one (a stage script run by hand or by a test) the project's
    own dvc.yaml, beside this package: the sections are a property of the code.
    """
    dvc_root = root if (root / "dvc.yaml").is_file() else Path(__file__).resolve().parents[1]
    try:
        declared: list[str] | None = stage_sections(dvc_stage, dvc_root)
    except (ParamsError, OSError):
        declared = None
    return declared if declared is not None else list(sections or ())


def _pipeline_parent(exp_id: str, prun: str, tags: dict[str, str]) -> str | None:
    """Under DVC, the parent run of this ``dvc repro`` (:func:`_parent_run`); else None."""
    if not in_pipeline():
        return None
    return _parent_run(exp_id, prun, {k: tags[k] for k in ("pipeline_run", "dvc_exp", "profile",
                                                            "mlflow.source.git.commit", "git_dirty")})


def _log_flat_params(chosen: dict[str, Any]) -> None:
    """The chosen sections flattened as the run's MLflow params, 90 per call (MLflow's batch limit is 100)."""
    import mlflow  # mlflow: heavy, lazy (module docstring)

    items = list(flatten(chosen).items())
    for k in range(0, len(items), 90):
        mlflow.log_params(dict(items[k : k + 90]))


def _set_parent_status(parent: str | None, status: str) -> None:
    """The parent run's end time follows its latest stage; FINISHED until a stage fails."""
    if parent:
        from mlflow.tracking import MlflowClient  # mlflow: heavy, lazy (module docstring)

        MlflowClient(tracking_uri()).set_terminated(parent, status=status)


@contextlib.contextmanager
def stage_run(
    stage: str,
    sections: Iterable[str] | None = None,
    inputs: Iterable[str | Path] = (),
    run_name: str | None = None,
    *,
    p: Params,
    log_params: bool = True,
    nested_tags: dict[str, str] | None = None,
) -> Iterator[Any]:
    """Open the MLflow run of one stage (or one matrix item) with the project's tags; open it
    when the work starts, so its duration is real and a crash leaves a FAILED run.

    ``p`` is the validated params (required: a stage never reads the file behind the caller's back):
    the run logs to the MLflow experiment ``p.tracking.experiment``. The params sections are dvc.yaml's
    list for the stage (:func:`robot.pipeline.stage_sections`), read from ``p.raw``: they are hashed
    into a tag and logged flattened as MLflow params. ``sections`` is only for runs that are not a
    dvc.yaml stage (``bench-eval``, tests): for a dvc.yaml stage it is ignored, so the list DVC reruns
    the stage on and the list hashed into its run are one. ``inputs`` are the stage's input paths
    (hashed). Under DVC each stage run is nested in one parent run per ``dvc repro`` (or queued
    experiment), found by the ``pipeline_run`` tag. Tags: ``stage`` (the dvc.yaml stage, e.g.
    ``evaluate``), ``dvc_stage`` (with the matrix item, ``evaluate@HYBRID``), MLflow's
    ``mlflow.source.git.commit``, ``git_dirty``, ``params_hash``, ``pipeline_run``, ``dvc_exp``,
    ``profile``, ``data_source``, ``evaluate_bench``, ``input.<path>``.
    """
    import mlflow  # mlflow: heavy, lazy (module docstring)

    ensure_store()
    dvc_stage = os.environ.get("DVC_STAGE", stage)
    root = workdir_root()
    chosen = select_sections(p.raw, _declared_sections(dvc_stage, root, sections), strict=False)
    exp_id = get_or_create_experiment(p.tracking.experiment)
    prun = pipeline_run_id()
    tags = _run_tags(root, dvc_stage, p, chosen, prun, inputs, nested_tags)
    parent = _pipeline_parent(exp_id, prun, tags)
    with mlflow.start_run(experiment_id=exp_id, run_name=run_name or dvc_stage, tags=tags,
                          parent_run_id=parent) as run:
        if log_params and chosen:
            _log_flat_params(chosen)
        try:
            yield run
        except BaseException as e:
            mlflow.set_tag("failure_reason", f"{type(e).__name__}: {e}"[:4000])
            mlflow.end_run(status="FAILED")
            _set_parent_status(parent, "FAILED")
            raise
    _set_parent_status(parent, "FINISHED")


def optional_stage_run(enabled: bool, stage: str, **kwargs: Any) -> contextlib.AbstractContextManager[Any]:
    """:func:`stage_run` when ``enabled``, else a context yielding None (``--no-mlflow``, ``log_mlflow: false``)."""
    return stage_run(stage, **kwargs) if enabled else contextlib.nullcontext(None)


def flatten(d: Any, prefix: str = "") -> dict[str, str]:
    """Nested params → {"a.b.c": "value"} with values truncated to MLflow's param limit."""
    out: dict[str, str] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    else:
        out[prefix.rstrip(".")] = json.dumps(d) if isinstance(d, (list, tuple)) else str(d)
        out[prefix.rstrip(".")] = out[prefix.rstrip(".")][:6000]
    return out


def run_record(run: Any) -> dict[str, str]:
    """What a stage writes into its outputs so its results stay traceable to the MLflow run."""
    return {
        "mlflow_run_id": run.info.run_id,
        "mlflow_experiment_id": run.info.experiment_id,
        "pipeline_run": run.data.tags.get("pipeline_run", ""),
    }


def _run_ids(d: Any) -> list[str]:
    """Every ``mlflow_run_id`` recorded in a stage's JSON output (top level or nested)."""
    out: list[str] = []
    if isinstance(d, dict):
        for k, v in d.items():
            if k == "mlflow_run_id" and isinstance(v, str) and v:
                out.append(v)
            else:
                out += _run_ids(v)
    return out


def foreign_results(paths: Iterable[str | Path], root: Path | None = None) -> dict[str, str]:
    """{output: where it came from} for outputs whose MLflow run is not in this store.

    On a fresh clone DVC rightly reruns nothing whose committed outputs match dvc.lock (e.g.
    ``twin_fidelity``), so their run ids point into the store of whoever committed them. The
    report names those files with the commit that last changed them instead of a dead link.
    """
    # mlflow: heavy, lazy (module docstring)
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    root = root or workdir_root()
    client = MlflowClient(ensure_store())
    out: dict[str, str] = {}
    files: list[Path] = []
    for p in paths:
        path = Path(p) if Path(p).is_absolute() else root / p
        files += sorted(path.glob("*.json")) if path.is_dir() else [path]
    for path in files:
        if path.suffix != ".json" or not path.is_file():
            continue
        try:
            ids = _run_ids(json.loads(path.read_text()))
        except ValueError:
            continue
        missing = []
        for rid in ids:
            try:
                client.get_run(rid)
            except MlflowException:
                missing.append(rid)
        if missing:
            rel = path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)
            sha = subprocess.run(["git", "log", "-1", "--format=%h", "--", rel], cwd=root, capture_output=True,
                                 text=True).stdout.strip()
            out[rel] = (f"MLflow run {missing[0][:12]} is not in this store: committed result from "
                        f"{'commit ' + sha if sha else 'an uncommitted copy'}")
    return out


def log_feature_inputs(tables: dict[str, tuple[Any, str | Path]], context: str = "training") -> None:
    """``mlflow.log_input`` for each feature table: {name: (DataFrame, path)}; the run's Datasets
    tab then shows each table's schema, row count and digest, and its source path."""
    import mlflow  # mlflow: heavy, lazy (module docstring)

    for name, (df, path) in tables.items():
        ds = mlflow.data.from_pandas(df, source=(workdir_root() / path).as_uri(), name=name)
        mlflow.log_input(ds, context=f"{context}.{name}")


MODEL_PREFIX = "spatiocoupled"
CHAMPION = "champion"  # the alias on the models of the last clean, complete default-profile `dvc repro`


def model_name(mode: str, profile: str) -> str:
    """The registered name: ``spatiocoupled-<mode>`` for the default profile (the committed results),
    ``spatiocoupled-<mode>-<profile>`` for any other (quick, tiny), so they never mix."""
    return f"{MODEL_PREFIX}-{mode}" if profile in ("", "default") else f"{MODEL_PREFIX}-{mode}-{profile}"


def register_model(model_uri: str, mode: str, run: Any) -> Any:
    """Register a logged model as :func:`model_name` (a new version per training run), tagged with
    the commit, dirty flag and pipeline run of the run that trained it. Only trained models: the
    caller skips modes without weights (``phy``)."""
    import mlflow  # mlflow: heavy, lazy (module docstring)

    tags = {k: run.data.tags.get(k, "") for k in ("mlflow.source.git.commit", "git_dirty", "pipeline_run",
                                                   "dvc_exp", "profile")}
    tags["git_commit"] = tags.pop("mlflow.source.git.commit")  # model versions have no source tags
    return mlflow.register_model(model_uri, model_name(mode, tags["profile"]), tags=tags)


def _trained_versions(client: Any, train_dir: Path, modes: list[str], root: Path) -> tuple[dict[str, Any], list[str]]:
    """{registered name: version} of the models behind ``<train_dir>/<mode>.json`` for each of
    ``modes`` (the training runs those files name), and the reasons any is missing or not clean."""
    found: dict[str, Any] = {}
    problems: list[str] = []
    for mode in modes:
        path = train_dir / f"{mode}.json"
        if not path.is_file():
            problems.append(f"{path.relative_to(root)} missing")
            continue
        rec = json.loads(path.read_text())
        if not rec.get("epochs"):  # no weights (phy): not a trained model
            continue
        name = model_name(mode, "default")
        hits = [v for v in client.search_model_versions(f"run_id = '{rec.get('mlflow_run_id', '')}'")
                if v.name == name]
        if not hits:
            problems.append(f"train@{mode}: its run {str(rec.get('mlflow_run_id'))[:12]} has no version of "
                            f"{name} in this store")
        elif hits[0].tags.get("git_dirty") != "false":
            problems.append(f"train@{mode}: trained on a dirty tree")
        else:
            found[name] = hits[0]
    return found, problems


def crown_champion(p: Params, report: dict[str, Any], root: Path | None = None) -> str:
    """Alias ``champion`` on the trained models of a clean, complete default-profile ``dvc repro``.

    Called by the report stage with its record (``reports/metrics/report.json``). Clean: the report
    run and every training run on a tree with no code or params change (``git_dirty`` false), not a
    DVC experiment. Complete: no report input missing, every trained mode's version in this store.
    Otherwise the alias stays where it was and the message says why. Returns a one-line message.
    The trained modes are ``p.train.modes``, their metrics under ``p.report.inputs["train_metrics"]``.
    """
    root = root or workdir_root()
    why: list[str] = []
    if p.profile != "default":
        why.append(f"profile {p.profile!r}, not default")
    if os.environ.get("DVC_EXP_NAME"):
        why.append(f"a DVC experiment ({os.environ['DVC_EXP_NAME']})")
    if report.get("missing_inputs"):
        why.append(f"report inputs missing: {', '.join(report['missing_inputs'])}")
    if not report.get("mlflow_run_id"):
        return f"no {CHAMPION}: the report logged no MLflow run"
    from mlflow.tracking import MlflowClient  # mlflow: heavy, lazy (module docstring)

    client = MlflowClient(ensure_store())
    if client.get_run(report["mlflow_run_id"]).data.tags.get("git_dirty") != "false":
        why.append("code or params differ from the commit (git_dirty)")
    versions, problems = _trained_versions(client, root / p.report.inputs["train_metrics"], p.train.modes, root)
    why += problems
    if why or not versions:
        return f"no {CHAMPION} alias set: " + ("; ".join(why) or "no trained model")
    for name, v in versions.items():
        client.set_registered_model_alias(name, CHAMPION, v.version)
        client.set_model_version_tag(name, v.version, "champion_report_run", report["mlflow_run_id"])
    return f"{CHAMPION}: " + ", ".join(f"{name} v{v.version}" for name, v in versions.items())
