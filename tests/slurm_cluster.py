"""The tests' Slurm: a real one-node cluster (this machine as controller and compute node) started for the
test session, as root, with every file of it in one private folder: munge with a fresh key on its own socket,
slurmctld and slurmd on free loopback ports, and the accounting that `sacct` reads (slurmdbd on a throw-away
MariaDB), which submitit polls a job's state with. The daemons are stopped by their pid files at the end and
the folder removed.

Where Slurm cannot be had (not root, the Debian packages missing) the tests that use it skip with one line
saying why; with PLAS_REQUIRE_SLURM=1 (`.ci/run`, which installs the packages) they fail instead."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

# The machine's temp folder, read at import (before tests/conftest.py points the session's at a private one):
# the folder's path goes into socket names, which must stay short (108 characters).
SYSTEM_TEMP = tempfile.gettempdir()
DAEMONS = ("slurmd", "slurmctld", "slurmdbd", "mariadbd", "munged")  # stopped in this order
PROGRAMS = ("munged", "slurmctld", "slurmd", "slurmdbd", "sbatch", "sacct", "sacctmgr", "scontrol",
            "mariadbd", "mariadb-install-db")
PACKAGES = "munge slurmctld slurmd slurmdbd slurm-client mariadb-server"
CLUSTER = "plastest"
KILL_WAIT_S = 30  # Slurm's default time between SIGTERM and SIGKILL


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def why_not() -> str | None:
    """Why no Slurm can be started here, or None."""
    if os.geteuid() != 0:
        return "the one-node Slurm runs its daemons as root, and this is not root"
    missing = [p for p in PROGRAMS if shutil.which(p, path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")
               is None]
    if missing:
        return f"Slurm's programs are missing ({', '.join(missing)}; apt-get install {PACKAGES})"
    return None


def _which(program: str) -> str:
    return shutil.which(program, path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin") or program


class Cluster:
    """A running one-node Slurm; `env` is what a command needs to use it (SLURM_CONF)."""

    def __init__(self) -> None:
        self.base = Path(tempfile.mkdtemp(prefix="plas-slurm-", dir=SYSTEM_TEMP))
        self.host = socket.gethostname()
        self.ports = {name: _free_port() for name in ("ctld", "slurmd", "dbd", "db")}
        self.conf = self.base / "slurm.conf"
        self.env = {"SLURM_CONF": str(self.conf)}
        self.history: dict[str, list[str]] = {}  # job id -> the sacct states seen (jobs())
        self.db: subprocess.Popen | None = None
        try:
            self._start()
        except BaseException:
            self.stop()
            raise

    # ---- files ---------------------------------------------------------------------------------------
    def path(self, *parts: str) -> Path:
        p = self.base.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def pid_file(self, daemon: str) -> Path:
        return self.path("run", f"{daemon}.pid")

    def log(self, daemon: str) -> str:
        p = self.base / "log" / f"{daemon}.log"
        return p.read_text(errors="replace") if p.is_file() else ""

    # ---- start ---------------------------------------------------------------------------------------
    def _start(self) -> None:
        self._munge()
        self._database()
        self._write_conf()  # (sacctmgr reads where slurmdbd listens from it)
        self._slurmdbd()
        self._slurm()

    def _run(self, *command: str, timeout: float = 120) -> subprocess.CompletedProcess:
        r = subprocess.run([_which(command[0]), *command[1:]], capture_output=True, text=True,
                           timeout=timeout, env={**os.environ, **self.env}, stdin=subprocess.DEVNULL)
        if r.returncode != 0:
            raise subprocess.CalledProcessError(r.returncode, command, r.stdout, r.stderr)
        return r

    def _munge(self) -> None:
        key = self.path("munge", "munge.key")
        key.write_bytes(os.urandom(1024))
        key.chmod(0o400)
        self.path("munge").chmod(0o700)
        self.socket = self.path("munge", "socket")
        self._run("munged", "--force", f"--socket={self.socket}", f"--key-file={key}",
                  f"--pid-file={self.pid_file('munged')}", f"--log-file={self.path('log', 'munged.log')}",
                  f"--seed-file={self.path('munge', 'seed')}")
        self._wait(lambda: self.socket.exists(), "munged's socket", "munged")

    def _database(self) -> None:
        data = self.path("db", "data")
        self._run("mariadb-install-db", f"--datadir={data}", "--user=root",
                  "--auth-root-authentication-method=normal", "--skip-test-db", timeout=300)
        log = self.path("log", "mariadbd.log")
        self.db = subprocess.Popen(
            [_which("mariadbd"), "--no-defaults", f"--datadir={data}", "--user=root",
             f"--socket={self.path('db', 'socket')}", f"--port={self.ports['db']}",
             "--bind-address=127.0.0.1", f"--pid-file={self.pid_file('mariadbd')}", f"--log-error={log}",
             "--skip-grant-tables", "--innodb-buffer-pool-size=32M", "--innodb-flush-log-at-trx-commit=0"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)

        def answers() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", self.ports["db"])) == 0

        self._wait(answers, "MariaDB", "mariadbd")

    def _slurmdbd(self) -> None:
        conf = self.path("slurmdbd.conf")
        conf.write_text(f"""AuthType=auth/munge
AuthInfo=socket={self.socket}
DbdHost=localhost
DbdAddr=127.0.0.1
DbdPort={self.ports['dbd']}
SlurmUser=root
LogFile={self.path('log', 'slurmdbd.log')}
PidFile={self.pid_file('slurmdbd')}
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort={self.ports['db']}
StorageUser=root
StorageLoc=slurm_acct_db
""")
        conf.chmod(0o600)
        self._run("slurmdbd")  # (its slurmdbd.conf: the one next to SLURM_CONF)
        self._wait(lambda: self._ok("sacctmgr", "-n", "list", "cluster"), "slurmdbd to answer sacctmgr",
                   "slurmdbd")
        self._run("sacctmgr", "-i", "add", "cluster", CLUSTER)

    def _write_conf(self) -> None:
        self.conf.write_text(f"""ClusterName={CLUSTER}
SlurmctldHost={self.host}(127.0.0.1)
SlurmctldPort={self.ports['ctld']}
SlurmdPort={self.ports['slurmd']}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={self.socket}
CredType=cred/munge
StateSaveLocation={self.path('state', 'ctld')}
SlurmdSpoolDir={self.path('state', 'slurmd')}
SlurmctldPidFile={self.pid_file('slurmctld')}
SlurmdPidFile={self.pid_file('slurmd')}
SlurmctldLogFile={self.path('log', 'slurmctld.log')}
SlurmdLogFile={self.path('log', 'slurmd.log')}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
KillWait={KILL_WAIT_S}
InactiveLimit=0
MinJobAge=600
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort={self.ports['dbd']}
AccountingStoragePass={self.socket}
NodeName={self.host} NodeAddr=127.0.0.1 CPUs={os.cpu_count() or 1} RealMemory={_memory_mb()} State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
""")

    def _slurm(self) -> None:
        self.path("state", "ctld").mkdir(parents=True, exist_ok=True)
        self.path("state", "slurmd").mkdir(parents=True, exist_ok=True)
        self._run("slurmctld", "-f", str(self.conf), "-i")
        self._run("slurmd", "-f", str(self.conf))
        self._wait(lambda: self.node_state() in ("idle", "mixed", "allocated"), "the node to be idle",
                   "slurmctld", "slurmd")

    # ---- queries -------------------------------------------------------------------------------------
    def _ok(self, *command: str) -> bool:
        try:
            self._run(*command, timeout=30)
            return True
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            return False

    def node_state(self) -> str:
        try:
            return self._run("sinfo", "-h", "-N", "-o", "%t", timeout=30).stdout.strip().rstrip("*~#!%$@^-")
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            return ""

    def _wait(self, ready, what: str, *daemons: str, timeout: float = 180) -> None:
        deadline = time.monotonic() + timeout
        while not ready():
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {d}:\n{self.log(d)[-2000:]}" for d in daemons)
                raise RuntimeError(f"the test Slurm: waited {timeout:.0f} s for {what}\n{logs}")
            time.sleep(0.2)

    def jobs(self, job_id: str) -> dict[str, str]:
        """sacct's state of each job of `job_id` (an array's tasks: ID_N), the latest run of each."""
        out = self._run("sacct", "-n", "-X", "-P", "-o", "JobID,State", "-j", job_id, timeout=60).stdout
        states = {}
        for line in out.splitlines():
            jid, _, state = line.partition("|")
            states[jid] = state.split()[0] if state else ""
            seen = self.history.setdefault(jid, [])
            if not seen or seen[-1] != states[jid]:
                seen.append(states[jid])  # the states the tests saw the job in, in order
        return states

    def squeue(self) -> dict[str, str]:
        """squeue's state of every job the controller holds (ID or ID_N -> state)."""
        out = self._run("squeue", "-h", "-o", "%i|%T", timeout=60).stdout
        return dict(line.split("|", 1) for line in out.splitlines() if "|" in line)

    def scontrol(self, *args: str) -> str:
        return self._run("scontrol", *args, timeout=60).stdout

    def job_field(self, job_id: str, field: str) -> str:
        m = re.search(rf"\b{field}=(\S*)", self.scontrol("show", "job", job_id))
        return m.group(1) if m else ""

    def wait_for(self, ready, what: str, timeout: float = 600) -> None:
        """Wait on a state (never a fixed sleep), with the daemons' logs if it never comes."""
        self._wait(ready, what, "slurmctld", "slurmd", timeout=timeout)

    # ---- stop ----------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Cancel what is still queued or running, stop the daemons by their pid files, end any process the
        cluster started that outlived them (a job step whose slurmd is gone), remove the folder."""
        if (self.base / "run" / "slurmctld.pid").is_file():
            try:
                if jobs := list(self.squeue()):
                    self._run("scancel", *jobs, timeout=60)
                self._wait(lambda: not self.squeue() and not self._ours(), "the jobs to end", "slurmd",
                           timeout=KILL_WAIT_S + 90)
            except (RuntimeError, subprocess.SubprocessError, OSError):
                pass  # (stopped anyway, below)
        for daemon in DAEMONS:
            pid_file = self.base / "run" / f"{daemon}.pid"
            try:
                pid = int(pid_file.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                continue
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                continue
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and _alive(pid):
                time.sleep(0.1)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        for pid in self._ours():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if getattr(self, "db", None) is not None:
            try:
                self.db.wait(timeout=60)  # (reaped: no zombie left)
            except subprocess.TimeoutExpired:
                self.db.kill()
        shutil.rmtree(self.base, ignore_errors=True)

    def _ours(self) -> list[int]:
        """The processes left of this cluster's jobs (slurmstepd, the job's shell, srun, the task): those
        whose environment names this cluster's slurm.conf, as every process slurmd and sbatch start has it."""
        mark = f"SLURM_CONF={self.conf}".encode()
        found = []
        for p in Path("/proc").iterdir():
            if not p.name.isdigit() or int(p.name) == os.getpid():
                continue
            try:
                if mark in (p / "environ").read_bytes().split(b"\0") and _alive(int(p.name)):
                    found.append(int(p.name))
            except OSError:
                continue
        daemons = set()
        for daemon in DAEMONS:
            try:
                daemons.add(int((self.base / "run" / f"{daemon}.pid").read_text().split()[0]))
            except (OSError, ValueError, IndexError):
                pass
        return [pid for pid in found if pid not in daemons and _parent(pid) not in daemons]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (our own child, not yet reaped) has stopped
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _parent(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _memory_mb() -> int:
    with open("/proc/meminfo") as f:
        kb = int(next(line for line in f if line.startswith("MemTotal:")).split()[1])
    return max(1024, kb // 1024 - 512)


@pytest.fixture(scope="session")
def slurm_cluster():
    """The session's one-node Slurm; where it cannot be had the test skips (PLAS_REQUIRE_SLURM=1: fails)."""
    reason = why_not()
    if reason is not None:
        if os.environ.get("PLAS_REQUIRE_SLURM") == "1":
            pytest.fail(f"PLAS_REQUIRE_SLURM=1 but {reason}")
        pytest.skip(f"no Slurm: {reason} (CI sets PLAS_REQUIRE_SLURM=1)")
    cluster = Cluster()
    try:
        yield cluster
    finally:
        cluster.stop()
