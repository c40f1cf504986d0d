"""The tests' PostgreSQL server: one throw-away cluster per test session (initdb, pg_ctl) on a free loopback
port, a fresh database for each test. Over TCP every user but OPEN_USER must give a password
(scram-sha-256)."""

from __future__ import annotations

import itertools
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

PASSWORD = "Pl4s@s3cret/77:x"  # the superuser's (plas), with characters a URL must escape
ESCAPED = "Pl4s%40s3cret%2F77%3Ax"
OPEN_USER = "plas_open"  # connects from 127.0.0.1 without a password
# The machine's temp folder, read at import: before tests/conftest.py points the session's at a private one
# inside pytest's folder (mode 700, which the server's user, nobody, cannot enter).
SYSTEM_TEMP = tempfile.gettempdir()
# First match wins: the server's own socket (the fixture's setup) and OPEN_USER are trusted, the rest need it.
HBA = f"""local all all trust
host all {OPEN_USER} 127.0.0.1/32 trust
host all all 127.0.0.1/32 scram-sha-256
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A running cluster; `database(owner)` makes a fresh database and returns its URL (without password)."""

    def __init__(self) -> None:
        # Directly in the machine's temp folder (removed at the end), not in pytest's: the server's user must
        # reach it.
        self.base = Path(tempfile.mkdtemp(prefix="plas-pg-", dir=SYSTEM_TEMP))
        self.as_user: list[str] = []
        self.port = _free_port()
        self.data = self.base / "data"
        self.names = itertools.count()
        try:
            self._start()
        except BaseException:
            self.stop()
            raise

    def _start(self) -> None:
        pw = self.base / "pw"
        pw.write_text(PASSWORD + "\n")
        if os.geteuid() == 0:  # postgres refuses to run as root: run it as an unprivileged user
            nobody = pwd.getpwnam("nobody")
            for p in (self.base, pw):
                os.chown(p, nobody.pw_uid, nobody.pw_gid)
            self.as_user = ["runuser", "-u", "nobody", "--"]
        self.run("initdb", "-D", str(self.data), "-U", "plas", "--auth=scram-sha-256", f"--pwfile={pw}",
                 "--no-sync", "-E", "UTF8")
        pw.unlink()
        (self.data / "pg_hba.conf").write_text(HBA)
        self.run("pg_ctl", "-D", str(self.data), "-l", str(self.base / "server.log"), "-w", "-t", "60", "-o",
                 f"-p {self.port} -k {self.base} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
        self.sql(f"CREATE ROLE {OPEN_USER} LOGIN")

    def run(self, *command: str) -> None:
        subprocess.run([*self.as_user, *command], check=True, capture_output=True, timeout=120)

    def sql(self, statement: str) -> None:
        psql = shutil.which("psql", path=str(Path(shutil.which("initdb")).parent)) or "psql"
        self.run(psql, "-h", str(self.base), "-p", str(self.port), "-U", "plas", "-d", "postgres", "-v",
                 "ON_ERROR_STOP=1", "-c", statement)

    def database(self, owner: str, driver: str = "") -> str:
        name = f"test{next(self.names)}"
        self.sql(f"CREATE DATABASE {name} OWNER {owner}")
        return f"postgresql{driver}://{owner}@127.0.0.1:{self.port}/{name}"

    def stop(self) -> None:
        subprocess.run([*self.as_user, "pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(self.base, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres_server():
    """The session's server; a missing initdb skips, or fails with PLAS_REQUIRE_POSTGRES=1 (CI)."""
    if shutil.which("initdb") is None or shutil.which("pg_ctl") is None:
        if os.environ.get("PLAS_REQUIRE_POSTGRES") == "1":
            pytest.fail("PLAS_REQUIRE_POSTGRES=1 but PostgreSQL's initdb/pg_ctl are not on PATH")
        pytest.skip("PostgreSQL's initdb/pg_ctl are not on PATH (CI sets PLAS_REQUIRE_POSTGRES=1)")
    server = Server()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def postgres_url(postgres_server) -> str:
    """A fresh database, as the plain URL the docs show (postgresql://: psycopg 3); no password needed."""
    return postgres_server.database(OPEN_USER)


@pytest.fixture
def postgres_with_password(postgres_server) -> str:
    """A fresh database whose user must give PASSWORD; the plain URL (postgresql://: psycopg 3) holds none.
    (The slow two-worker test uses postgresql+psycopg2://, so both drivers meet a real server.)"""
    return postgres_server.database("plas")
