"""Guards around ``ray.init``: fail fast on a cluster address that nothing answers, and make a
local cluster die with the driver that started it.

Joining: Ray, given an ``address``, retries an unreachable GCS for many minutes, printing a
warning every few seconds. :func:`probe_address` connects to the address's TCP port first (for
``auto``: the cluster that ``RAY_ADDRESS`` or Ray's address file names) and raises a one-line
:class:`~primal2.errors.ConfigError` when nothing listens; :func:`short_join_timeouts` bounds the
wait when something listens but no GCS answers.

Owning: Ray ties the processes the driver starts (GCS, raylet, monitor, API server) to it with
``PR_SET_PDEATHSIG``, but the raylet's agents (``ray::DashboardAgent``, ``ray::RuntimeEnvAgent``)
outlive a driver killed with ``kill -9``: they notice the raylet's death, then block for a minute
or more reporting it to the dead GCS. A :class:`Reaper` is a small process of its own session that
holds a pipe from the driver; when the pipe closes (the driver ended, however it ended) it kills
whatever is left of the driver's Ray session. Run as ``python -m primal2.parallel.guard
DRIVER_PID RAY_TEMP_DIR`` it is that process.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from primal2.errors import ConfigError

PROBE_SECONDS = 5.0
"""how long the TCP probe of a cluster address waits for a connection"""

JOIN_TIMEOUTS = {
    "RAY_gcs_server_port_wait_time_s": "1",
    "RAY_gcs_rpc_server_connect_timeout_s": "3",
    "RAY_py_gcs_connect_timeout_s": "5",
}
"""Ray's GCS connection knobs while joining: one attempt of about 11 s, not 20 of about 40 s"""

REAP_GRACE = 2.0
"""seconds a session's processes get to end after SIGTERM before SIGKILL"""

_GCS_PORT, _CLIENT_PORT = 6379, 10001


# ----------------------------------------------------------------------------------- joining
def cluster_endpoint(address: str) -> tuple[str, int, str]:
    """``(host, port, origin)`` that Ray, joining ``address``, will connect to; ``origin``
    says where an ``auto`` address was found ("" otherwise). Raises :class:`ConfigError` for a
    malformed address, or for ``auto`` when no cluster is recorded on this machine."""
    origin = ""
    text = address
    if address == "auto":
        text = os.environ.get("RAY_ADDRESS", "")
        origin = "RAY_ADDRESS"
        if not text or text == "auto":
            path = ray_address_file()
            if not path.is_file() or not path.read_text().strip():
                raise ConfigError(
                    "ray: cannot start or join auto (no running cluster is recorded: RAY_ADDRESS "
                    f"is unset and {path} does not exist; start one with `ray start --head`, or "
                    "give ray.address=HOST:PORT)"
                )
            text, origin = path.read_text().strip(), str(path)
    client = text.startswith("ray://")
    rest = text.split("://", 1)[1] if "://" in text else text
    host, sep, port = rest.rstrip("/").rpartition(":")
    if not sep:
        host, port = rest.rstrip("/"), str(_CLIENT_PORT if client else _GCS_PORT)
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            f"ray.address={address!r} is not HOST:PORT, ray://HOST:PORT or auto"
            + (f" (read from {origin})" if origin else "")
        )
    if not client and host in ("localhost", "127.0.0.1", "::1"):
        # Ray swaps a loopback GCS address for this node's IP before connecting.
        import ray.util

        host = ray.util.get_node_ip_address()
    return host, int(port), origin


def probe_address(address: str, timeout: float = PROBE_SECONDS) -> None:
    """Raise a one-line :class:`ConfigError` unless something accepts TCP connections at the
    cluster address ``address`` within ``timeout`` seconds."""
    host, port, origin = cluster_endpoint(address)
    where = f"{host}:{port}" + (f", from {origin}" if origin else "")
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return
    except TimeoutError:
        why = f"no answer from {where} within {timeout:g} s"
    except OSError as e:
        why = f"nothing listens at {where}: {e.strerror or e}"
    raise ConfigError(f"ray: cannot start or join {address} ({why})")


@contextlib.contextmanager
def short_join_timeouts() -> Iterator[None]:
    """Set :data:`JOIN_TIMEOUTS` (those the user has not set) for a ``ray.init`` that joins a
    cluster. A join that fails puts Ray's defaults back; one that succeeds keeps the shorter
    connect timeouts, which only matter while connecting."""
    added = {k: v for k, v in JOIN_TIMEOUTS.items() if k not in os.environ}
    os.environ.update(added)
    _reload_ray_config()
    try:
        yield
    except BaseException:
        for k in added:
            os.environ.pop(k, None)
        _reload_ray_config()
        raise
    for k in added:
        os.environ.pop(k, None)


def _reload_ray_config() -> None:
    """Make Ray's core read its ``RAY_*`` variables again: it reads them once, at the first use
    (an import may be enough), and again only on an explicit initialize."""
    try:
        from ray._raylet import Config
    except ImportError:  # another Ray: only the Python-side retry count is shortened
        return
    with contextlib.suppress(AttributeError):
        Config.initialize("")


# ----------------------------------------------------------------------------------- owning
def ray_address_file() -> Path:
    """Where ``ray start`` records the address of this machine's cluster."""
    return ray_temp_dir() / "ray_current_cluster"


def ray_temp_dir() -> Path:
    """Ray's temp dir (``RAY_TMPDIR`` or the system temp dir, then ``ray``), where sessions live."""
    import tempfile

    return Path(os.environ.get("RAY_TMPDIR") or tempfile.gettempdir()) / "ray"


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _holds_path_under(pid: int, folder: str) -> bool:
    """Whether process ``pid`` has its cwd or an open file under ``folder``."""
    proc = Path(f"/proc/{pid}")
    with contextlib.suppress(OSError):
        if os.readlink(proc / "cwd").startswith(folder):
            return True
    try:
        fds = os.listdir(proc / "fd")
    except OSError:
        return False
    for fd in fds:
        with contextlib.suppress(OSError):
            if os.readlink(proc / "fd" / fd).startswith(folder):
                return True
    return False


def session_processes(session_dir: str | Path, exclude: tuple[int, ...] = ()) -> list[int]:
    """Pids of this user's processes that belong to the Ray session at ``session_dir``: those
    whose command line names it (GCS, raylet, monitor, API server, log monitor) and the ``ray::``
    ones (workers, agents: their command line is rewritten) that hold a file in it. A driver that
    joined the session is neither, so it is never listed."""
    folder = str(session_dir).rstrip("/") + "/"
    # The dir itself as a whole argument, or a path under it.
    names = (folder[:-1].encode() + b"\0", folder.encode())
    uid = os.getuid()
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in exclude or int(entry) == os.getpid():
            continue
        pid = int(entry)
        try:
            if os.stat(f"/proc/{pid}").st_uid != uid:
                continue
        except OSError:
            continue
        cmd = _cmdline(pid)
        if any(n in cmd for n in names) or (
            cmd.startswith(b"ray::") and _holds_path_under(pid, folder)
        ):
            pids.append(pid)
    return pids


def reap(session_dir: str | Path, exclude: tuple[int, ...] = (), grace: float = REAP_GRACE) -> int:
    """SIGTERM the processes of a Ray session, SIGKILL those left after ``grace`` seconds; return
    how many there were."""
    pids = session_processes(session_dir, exclude)
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGTERM)
    end = time.monotonic() + grace
    left = pids
    while left and time.monotonic() < end:
        time.sleep(0.1)
        left = [p for p in session_processes(session_dir, exclude) if p in pids]
    # A second look also catches a process started while the first ones went down.
    for pid in set(left) | set(session_processes(session_dir, exclude)):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    return len(pids)


class Reaper:
    """The process that ends a local Ray session when its driver ends.

    Start it before ``ray.init`` (a driver killed during the start is covered too: the session
    dir is then found by the driver's pid, which Ray puts in its name), :meth:`watch` the session
    dir once known, and :meth:`close` it after ``ray.shutdown``."""

    def __init__(self) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "primal2.parallel.guard", str(os.getpid()), str(ray_temp_dir())],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            # Its own session: the terminal's Ctrl-C or a kill of the driver's process group
            # must not take it down before it has cleaned up.
            start_new_session=True,
        )

    def watch(self, session_dir: str) -> None:
        """Tell the reaper which session to end."""
        self._send(f"watch {session_dir}\n")

    def close(self, timeout: float = 10.0) -> None:
        """The driver is done with Ray: let the reaper clear any leftover and exit."""
        self._send("done\n")
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def _send(self, line: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._proc.stdin.write(line.encode())
            self._proc.stdin.flush()


def _find_session(temp_dir: Path, driver_pid: int) -> str | None:
    """The newest session dir that the driver ``driver_pid`` started (Ray names it
    ``session_DATE_PID``)."""
    found = sorted(temp_dir.glob(f"session_*_{driver_pid}"), key=lambda p: p.name)
    return str(found[-1]) if found else None


def _wait_for_driver(driver_pid: int) -> tuple[str | None, bool]:
    """Read the driver's pipe until it says ``done``, closes, or the driver is gone; return the
    session dir it named and whether it said ``done``."""
    import select

    fd, buf, session = sys.stdin.fileno(), b"", None
    while True:
        if not select.select([fd], [], [], 0.5)[0]:
            # A child the driver forked may hold the pipe open after the driver died: the parent
            # pid changing (to init or a subreaper) tells it too. What the pipe holds is read
            # first, so a driver that died early still names its session.
            if os.getppid() != driver_pid:
                break
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            text = line.decode(errors="replace").strip()
            if text.startswith("watch "):
                session = text[len("watch ") :].strip()
            elif text == "done":
                return session, True
    return session, False


def main(argv: list[str]) -> int:
    """The reaper: wait for the driver to finish or die, then end the session it started."""
    driver_pid, temp_dir = int(argv[0]), Path(argv[1])
    # The terminal's signals are the driver's business; this process must outlive it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    session, done = _wait_for_driver(driver_pid)
    # Never told (the driver ended inside ray.init): Ray names the session after the driver.
    session = session or _find_session(temp_dir, driver_pid)
    if session is None:
        return 0
    if done:
        # ray.shutdown() has stopped the session already; give stragglers time to finish.
        end = time.monotonic() + REAP_GRACE
        while session_processes(session, (driver_pid,)) and time.monotonic() < end:
            time.sleep(0.1)
    reap(session, (driver_pid,))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
