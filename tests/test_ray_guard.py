"""Ray's start and end: an unreachable ``ray.address`` fails within seconds (record, train and
evaluate share the path), and a local cluster dies with the driver that started it."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.config import TINY_TRAINING

from primal2.errors import ConfigError
from primal2.parallel import RayConfig, ray_session
from primal2.parallel.guard import probe_address, ray_temp_dir, session_processes

ROOT = Path(__file__).resolve().parents[1]


def _closed_port() -> int:
    """A local TCP port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------------- probing
def test_probe_refuses_a_port_nothing_listens_on():
    port = _closed_port()
    with pytest.raises(
        ConfigError, match=re.escape(f"cannot start or join 127.0.0.1:{port} (nothing")
    ):
        probe_address(f"127.0.0.1:{port}")
    with pytest.raises(ConfigError, match="nothing listens"):
        probe_address(f"ray://127.0.0.1:{port}")


def test_probe_accepts_a_listening_port():
    with socket.socket() as s:
        s.bind(("", 0))
        s.listen()
        probe_address(f"127.0.0.1:{s.getsockname()[1]}")
        probe_address(f"ray://127.0.0.1:{s.getsockname()[1]}")


@pytest.mark.parametrize("address", ["bogus:port", "host:0", ":6379"])
def test_probe_names_a_malformed_address(address):
    with pytest.raises(ConfigError, match=re.escape(f"ray.address={address!r} is not HOST:PORT")):
        probe_address(address)


def test_auto_needs_a_recorded_cluster(tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    record = tmp_path / "ray" / "ray_current_cluster"
    with pytest.raises(ConfigError, match=re.escape(f"{record} does not exist")):
        probe_address("auto")
    # A stale record (its cluster gone) names where the address came from.
    record.parent.mkdir()
    record.write_text(f"127.0.0.1:{_closed_port()}\n")
    with pytest.raises(ConfigError, match=re.escape(f"from {record}")):
        probe_address("auto")
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{_closed_port()}")
    with pytest.raises(ConfigError, match="from RAY_ADDRESS"):
        probe_address("auto")


def test_ray_session_refuses_an_unreachable_address_before_ray_init():
    import ray

    cfg = RayConfig(address=f"127.0.0.1:{_closed_port()}", num_cpus=2)
    with pytest.raises(ConfigError, match=re.escape("ray: cannot start or join 127.0.0.1:")):
        with ray_session(cfg):
            pass
    assert not ray.is_initialized()


def test_a_local_session_starts_its_own_cluster_beside_a_recorded_one(monkeypatch):
    """Another cluster recorded on this machine (``ray start``, another user's job) is not
    joined: a local session starts its own, with its own CPUs."""
    import tempfile

    import ray

    # A short folder: Ray's socket paths under it must fit in 107 bytes.
    tmp = tempfile.TemporaryDirectory(prefix="p2r", dir="/tmp")
    tmp_path = Path(tmp.name)
    monkeypatch.setenv("RAY_TMPDIR", str(tmp_path))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    (tmp_path / "ray").mkdir()
    (tmp_path / "ray" / "ray_current_cluster").write_text(f"127.0.0.1:{_closed_port()}\n")
    with ray_session(RayConfig(num_cpus=1)) as cpus:
        assert cpus == 1 and ray.get(ray.put(3)) == 3
    assert not ray.is_initialized()
    tmp.cleanup()


# ----------------------------------------------------------------------------------- the CLI
def _unreachable(tmp_path: Path, *args: str, address: str | None = None) -> None:
    """Run ``python -m primal2 ARGS ray.address=...`` against a closed port; it must fail as a
    user error, one line, well before the subprocess timeout (Ray alone retries for minutes)."""
    address = address or f"127.0.0.1:{_closed_port()}"
    # A cluster without token auth: Ray then tries to connect instead of refusing at once for
    # want of a token.
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    env.pop("HYDRA_FULL_ERROR", None)
    out = subprocess.run(
        [sys.executable, "-m", "primal2", *args, f"ray.address={address}"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr[-3000:]
    err = [line for line in out.stderr.replace("\r", "\n").splitlines() if line.strip()]
    err = [line for line in err if "|" not in line]  # a progress bar at 0 %, if any
    assert len(err) == 1 and "Traceback" not in out.stderr, out.stderr[-3000:]
    assert err[0].startswith(f"error: ray: cannot start or join {address} (nothing listens at ")
    assert err[0].endswith("Connection refused)")


@pytest.mark.slow
def test_record_with_an_unreachable_address(tmp_path):
    _unreachable(
        tmp_path,
        "task=record",
        "expert=pibt",
        "dataset.name=X",
        f"dataset.root={tmp_path}",
        "dataset.episodes=4",
        f"hydra.run.dir={tmp_path / 'run'}",
    )


@pytest.mark.slow
@pytest.mark.parametrize("learner", ["+experiment=primal2", "learner=dagger"])
def test_training_with_an_unreachable_address(tmp_path, learner):
    _unreachable(
        tmp_path,
        "task=train",
        learner,
        *TINY_TRAINING,
        "learner.max_episodes=2",
        "ray.enabled=true",
        f"hydra.run.dir={tmp_path / 'run'}",
    )


@pytest.mark.slow
def test_evaluate_with_an_unreachable_address(tmp_path):
    _unreachable(
        tmp_path,
        "task=evaluate",
        "suite=smoke",
        "planner=greedy",
        "ray.enabled=true",
        f"hydra.run.dir={tmp_path / 'run'}",
    )


@pytest.mark.slow
def test_an_address_that_answers_but_is_no_cluster(tmp_path):
    # Something listens (a wrong port, a proxy) but no GCS answers: Ray's retries are shortened.
    with socket.socket() as s:
        s.bind(("", 0))
        s.listen(64)
        address = f"127.0.0.1:{s.getsockname()[1]}"
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "primal2",
                "task=record",
                "expert=pibt",
                "dataset.name=X",
                f"dataset.root={tmp_path}",
                f"hydra.run.dir={tmp_path / 'run'}",
                f"ray.address={address}",
            ],
            cwd=tmp_path,
            env={**os.environ, "RAY_AUTH_MODE": "disabled"},
            capture_output=True,
            text=True,
            timeout=90,
        )
    assert out.returncode == 2, out.stderr[-3000:]
    assert (
        out.stderr.strip()
        .splitlines()[-1]
        .startswith(f"error: ray: cannot start or join {address} (")
    )


@pytest.mark.slow
def test_joining_a_running_cluster_still_works(tmp_path):
    head = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import ray, sys\n"
            "c = ray.init(num_cpus=1, object_store_memory=10**9, include_dashboard=False)\n"
            "print(c.address_info['gcs_address'], flush=True)\n"
            "sys.stdin.read()\n"
            "ray.shutdown()\n",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        address = head.stdout.readline().strip()
        port = address.rsplit(":", 1)[1]
        import ray

        for a in (address, f"127.0.0.1:{port}"):
            with ray_session(RayConfig(address=a, num_cpus=1)) as cpus:
                assert cpus == 1 and ray.get(ray.put(7)) == 7
            assert not ray.is_initialized()
            assert "RAY_py_gcs_connect_timeout_s" not in os.environ
    finally:
        head.communicate("", timeout=60)


# ----------------------------------------------------------------------------------- owning
def _members(session_dir: Path) -> dict[int, str]:
    """Every process of this user that names ``session_dir`` in its command line or holds a
    file (or its cwd) in it: the session's processes, whatever their title."""
    folder, found = str(session_dir), {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        proc = Path("/proc", entry)
        try:
            if proc.stat().st_uid != os.getuid():
                continue
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            links = [os.readlink(proc / "cwd")]
            for fd in os.listdir(proc / "fd"):
                with contextlib.suppress(OSError):
                    links.append(os.readlink(proc / "fd" / fd))
        except OSError:
            continue
        if folder in cmd or any(link.startswith(folder) for link in links):
            found[int(entry)] = cmd.strip()
    return found


def _kill_all(pids) -> None:
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def test_the_reaper_ends_a_session_when_its_driver_is_killed(tmp_path):
    # Without Ray: a fake session dir, one process naming it, one ``ray::`` process holding a
    # file in it (as Ray's agents do), and a driver that starts a reaper and is SIGKILLed.
    session = tmp_path / "session_x"
    (session / "logs").mkdir(parents=True)
    named = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", str(session)])
    agent = subprocess.Popen(
        ["bash", "-c", f"exec -a ray::FakeAgent sleep 120 3>{session}/logs/agent.log"]
    )
    stranger = subprocess.Popen(["sleep", "120"])
    driver = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import os, time\n"
            "from primal2.parallel.guard import Reaper\n"
            "r = Reaper(); r.watch(os.environ['SESSION']); print('ready', flush=True)\n"
            "time.sleep(120)\n",
        ],
        cwd=ROOT,
        env={**os.environ, "SESSION": str(session)},  # not in its command line
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert driver.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 30
        while len(session_processes(session)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sorted(session_processes(session)) == sorted([named.pid, agent.pid])
        driver.kill()
        driver.wait()
        for p in (named, agent):
            p.wait(timeout=30)
        assert stranger.poll() is None
    finally:
        _kill_all([named.pid, agent.pid, stranger.pid, driver.pid])
        for p in (named, agent, stranger, driver):
            p.wait()


#: Process titles of a Ray session that run no task.
AGENTS_AND_IDLE = {"ray::DashboardAgent", "ray::RuntimeEnvAgent", "ray::IDLE"}


@pytest.mark.slow
def test_sigkilled_recording_driver_leaves_no_ray_process(tmp_path):
    driver = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "primal2",
            "task=record",
            "expert=pibt",
            "dataset.name=X",
            f"dataset.root={tmp_path}",
            "dataset.episodes=5000",
            "ray.num_cpus=2",
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    session, members = None, {}
    try:
        # Up: Ray named the session after the driver's pid; its agents and workers run.
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and driver.poll() is None:
            found = sorted(ray_temp_dir().glob(f"session_*_{driver.pid}"))
            if found:
                session = found[-1]
                members = _members(session)
                titles = " ".join(members.values())
                # The agents, and a worker running a recording task (a ray:: title of its own).
                working = any(
                    t.startswith("ray::") and t.split()[0] not in AGENTS_AND_IDLE
                    for t in members.values()
                )
                if working and all(t in titles for t in ("DashboardAgent", "RuntimeEnvAgent")):
                    break
            time.sleep(0.5)
        else:
            pytest.fail(f"the session did not come up: {session}, {members}")
        assert driver.poll() is None
        driver.kill()
        driver.wait()
        deadline = time.monotonic() + 30
        while _members(session) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert _members(session) == {}
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        if session is not None:
            _kill_all(_members(session))
