"""Team scale helpers: the `mlflow server` command line for a lab, and bounded local services.

The lab's shared store is an ``mlflow server`` on PostgreSQL with a proxied artifact store
(docs/team.md). :func:`mlflow_server_command` builds that command line in one place, so the
docs, the tests and a lab's launcher agree. :func:`local_mlflow_server` starts one on
127.0.0.1 for tests and local trials, waits (bounded) until it answers, and stops it.
Nothing here is used by the pipeline itself: stages only read ``MLFLOW_TRACKING_URI``
(robot.tracking).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def mlflow_server_command(
    backend_store_uri: str,
    artifacts_destination: str,
    host: str = "127.0.0.1",
    port: int = 5000,
    allowed_hosts: Sequence[str] = (),
    workers: int = 2,
    mlflow: str | None = None,
) -> list[str]:
    """``mlflow server`` for a lab: SQL backend, artifacts proxied by the server.

    ``host`` is the interface bound (127.0.0.1 for one machine; the lab's LAN address or
    0.0.0.0 to share it). ``allowed_hosts`` are the Host headers accepted beyond MLflow's
    default (localhost and private IPs): the DNS name the lab uses, e.g.
    ``["mlflow.lab.example:5000"]``. ``artifacts_destination`` is a folder or ``s3://bucket/prefix``;
    clients then never need storage credentials, only the server does.
    """
    exe = mlflow or str(Path(sys.executable).with_name("mlflow"))
    cmd = [
        exe,
        "server",
        "--backend-store-uri",
        backend_store_uri,
        "--artifacts-destination",
        artifacts_destination,
        "--serve-artifacts",
        "--host",
        host,
        "--port",
        str(port),
        "--workers",
        str(workers),
    ]
    if allowed_hosts:
        cmd += ["--allowed-hosts", ",".join(allowed_hosts)]
    return cmd


def wait_http(url: str, timeout: float, proc: subprocess.Popen | None = None) -> None:
    """Wait until ``url`` answers 200, at most ``timeout`` seconds; fail early if ``proc`` died."""
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode} before answering {url}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, OSError) as e:
            last = e
        time.sleep(0.3)
    raise TimeoutError(f"{url} did not answer within {timeout:.0f} s (last error: {last})")


def stop_process(proc: subprocess.Popen, timeout: float = 15) -> None:
    """SIGTERM the process group started with ``start_new_session``, then SIGKILL if needed."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout)


@contextlib.contextmanager
def local_mlflow_server(
    backend_store_uri: str,
    artifacts_destination: str | Path,
    log_path: str | Path,
    timeout: float = 120,
    workers: int = 1,
    env: dict[str, str] | None = None,
) -> Iterator[str]:
    """Run ``mlflow server`` on 127.0.0.1 (free port) for the block; yields its http URL."""
    port = free_port()
    cmd = mlflow_server_command(
        backend_store_uri, str(artifacts_destination), host="127.0.0.1", port=port, workers=workers
    )
    run_env = dict(os.environ if env is None else env)
    run_env.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    run_env.setdefault("DO_NOT_TRACK", "true")
    url = f"http://127.0.0.1:{port}"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=run_env, start_new_session=True
        )
        try:
            wait_http(url + "/health", timeout, proc)
            yield url
        finally:
            stop_process(proc)


def with_driver(uri: str, driver: str = "psycopg2") -> str:
    """``postgresql://…`` → ``postgresql+psycopg2://…``: SQLAlchemy 2.1 defaults to psycopg 3,
    while the ``team`` extra installs psycopg2-binary; naming the driver avoids the guess."""
    scheme, sep, rest = uri.partition("://")
    if scheme in ("postgresql", "postgres") and sep:
        return f"postgresql+{driver}://{rest}"
    return uri


class PostgresUnavailable(RuntimeError):
    """No PostgreSQL server binaries and no way to install them here (scripts/postgres.sh exit 3)."""


def postgres_script() -> Path:
    return REPO / "scripts" / "postgres.sh"


@contextlib.contextmanager
def local_postgres(folder: str | Path, timeout: float = 900) -> Iterator[str]:
    """A throwaway PostgreSQL cluster in ``folder`` (scripts/postgres.sh); yields its URI."""
    script = postgres_script()
    out = subprocess.run(
        ["bash", str(script), "start", str(folder)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if out.returncode == 3:
        raise PostgresUnavailable(out.stderr.strip()[-2000:])
    if out.returncode != 0:
        raise RuntimeError(f"postgres.sh start failed ({out.returncode}): {out.stderr[-2000:]}")
    uri = out.stdout.strip().splitlines()[-1]
    try:
        yield uri
    finally:
        subprocess.run(["bash", str(script), "stop", str(folder)], capture_output=True, timeout=120)
