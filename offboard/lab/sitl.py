"""Real autopilot SITL processes (ArduCopter, PX4) for tests and ``offboard demo --autopilot
ardupilot-sitl``: pure process management (no pymavlink; readiness over MAVLink is
``offboard.lab.sitl_ready``).

- :func:`find_binary` (from :mod:`offboard.mavlink.firmware`) locates the firmware: an explicit
  path (``--sitl-binary``), else the environment, else ``../shared/sitl/...`` beside the
  repository or the working directory; not found: :class:`SitlNotFound`, naming every path tried.
- :func:`claim_instance` picks an instance number whose ports are free and holds a lock file
  per instance (``flock``), so parallel runs never share one.
- :class:`ArduPilotSitl` starts ``arducopter`` in a fresh temporary folder (it writes
  ``eeprom.bin`` and ``logs/`` into its working folder) on loopback, its MAVLink on SERIAL0
  sent to a free UDP port of 127.0.0.1 (``--serial0 udpclient:...``), console output to
  ``arducopter.log`` in that folder; it waits for the first MAVLink datagram. As a context
  manager it always stops the process (SIGTERM, then SIGKILL, bounded) and leaves the folder
  (with ``logs/``, the dataflash ``.BIN``) for the caller to copy (:meth:`SitlProcess.copy_to`)
  or remove (:meth:`SitlProcess.remove_folder`).
- :class:`Px4Sitl` does the same for PX4 through its ``run.sh WORKDIR INSTANCE`` (which starts
  ``px4`` in the background with ``setsid`` and prints its PID); PX4 sends its offboard link
  to UDP 127.0.0.1:14540+N.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, Mapping, Optional, Sequence

from offboard.mavlink.firmware import (ENV_BINARY, LABEL, REPO_ROOT, SHARED_BINARY, Autopilot,  # noqa: F401 (the API)
                                       BinaryChoice, SitlError, SitlNotFound, binary_candidates, find_binary,
                                       px4_run_script, why_unusable)


ENV_INSTANCES = "OFFBOARD_SITL_INSTANCES"  # e.g. "3,4,6,7": the instance numbers we may take

# Instances 0..2 (the README's examples, manual runs) and 5 are left to people on a shared
# machine; OFFBOARD_SITL_INSTANCES overrides.
DEFAULT_INSTANCES: tuple[int, ...] = (3, 4, 6, 7)
ARDUPILOT_HOME = "-35.363261,149.165230,584,353"  # ArduPilot's CMAC test field (lat, lon, alt AMSL, heading)
LOOPBACK = "127.0.0.1"
MAVLINK_MAGIC = (0xFD, 0xFE)  # first byte of a MAVLink 2 / 1 frame


# --- locating the binary ------------------------------------------------------------------------


def _is_stub(f: Path) -> bool:
    """A ``bin/px4-*`` that should be a link to ``px4`` but is a file holding the text "px4"
    (what copying the tree without ``cp -P`` leaves)."""
    try:
        return f.is_file() and not f.is_symlink() and f.stat().st_size <= 8 and f.read_bytes().strip() == b"px4"
    except OSError:
        return False


def px4_tree(px4_binary: Path, into: Path) -> Path:
    """The ``run.sh`` to start: the given tree's own, or, when its ``bin/px4-*`` command links
    are stub files (the startup script then fails with "px4-param: Permission denied"), that
    of a tree of links built in ``into/.px4`` with those commands linked to ``px4`` (run.sh
    takes its folder from its own path, ``px4`` puts its folder first in PATH)."""
    real = Path(px4_binary).parent.parent
    bin_dir = real / "bin"
    entries = sorted(bin_dir.iterdir())
    stubs = {f.name for f in entries if f.name.startswith("px4-") and _is_stub(f)}
    if not stubs:
        return real / "run.sh"
    shadow = Path(into) / ".px4"
    (shadow / "bin").mkdir(parents=True)
    for f in entries:
        os.symlink("px4" if f.name in stubs else f, shadow / "bin" / f.name)
    for f in sorted(real.iterdir()):
        if f.name != "bin":
            os.symlink(f, shadow / f.name)
    return shadow / "run.sh"


# --- instances, ports, locks ---------------------------------------------------------------------

@dataclass(frozen=True)
class Port:
    proto: Literal["tcp", "udp"]
    number: int


def ardupilot_ports(instance: int) -> tuple[Port, ...]:
    """What ``arducopter -I N`` binds (every interface): SERIAL0..2 TCP 5760/5762/5763 and the
    RC input UDP 5501, each + 10 N (SERIAL0 is not bound when sent elsewhere, but another
    instance N may have it)."""
    k = 10 * instance
    return (Port("tcp", 5760 + k), Port("tcp", 5762 + k), Port("tcp", 5763 + k), Port("udp", 5501 + k))


def px4_ports(instance: int) -> tuple[Port, ...]:
    """What ``px4 -i N`` binds (every interface, UDP): its MAVLink links' local ports 14580+N
    (offboard), 18570+N (GCS), 13030+N, 14280+N, 19450+N, and the port its offboard link
    sends to (14540+N), which our side binds."""
    return tuple(Port("udp", base + instance) for base in (14540, 14580, 18570, 13030, 14280, 19450))


def port_free(port: Port) -> bool:
    """Nothing bound to it on any interface (a TCP port in TIME_WAIT counts as free, as it
    does for a server binding with SO_REUSEADDR)."""
    kind = socket.SOCK_STREAM if port.proto == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, kind) as s:
        if port.proto == "tcp":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port.number))
        except OSError:
            return False
    return True


@dataclass
class InstanceLock:
    """An instance number held through an exclusive ``flock`` on its lock file."""

    autopilot: Autopilot
    instance: int
    path: Path
    fd: Optional[int] = None

    def release(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)


def lock_path(autopilot: Autopilot, instance: int, lock_dir: Optional[Path] = None) -> Path:
    return Path(lock_dir or tempfile.gettempdir()) / f"offboard-sitl-{autopilot}-{instance}.lock"


def instances_from_env(env: Optional[Mapping[str, str]] = None) -> tuple[int, ...]:
    """``$OFFBOARD_SITL_INSTANCES`` (comma-separated), else :data:`DEFAULT_INSTANCES`."""
    text = (os.environ if env is None else env).get(ENV_INSTANCES, "").strip()
    if not text:
        return DEFAULT_INSTANCES
    try:
        vals = tuple(int(x) for x in text.replace(" ", "").split(",") if x)
    except ValueError:
        raise SitlError(f"${ENV_INSTANCES}={text!r}: expected comma-separated instance numbers") from None
    if not vals or any(not 0 <= v <= 99 for v in vals):
        raise SitlError(f"${ENV_INSTANCES}={text!r}: instance numbers must be 0..99")
    return vals


def claim_instance(autopilot: Autopilot, candidates: Optional[Sequence[int]] = None,
                   lock_dir: Optional[Path] = None) -> InstanceLock:
    """The first candidate instance that no other of our runs holds (its lock file is free)
    and whose ports nothing has bound; its lock is held until :meth:`InstanceLock.release`."""
    candidates = tuple(candidates) if candidates is not None else instances_from_env()
    ports_of = ardupilot_ports if autopilot == "ardupilot" else px4_ports
    busy = []
    for n in candidates:
        path = lock_path(autopilot, n, lock_dir)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                busy.append(f"{n} locked")
                continue
            raise SitlError(f"{path}: cannot lock ({exc.strerror or exc})") from None
        taken = [f"{p.proto} {p.number}" for p in ports_of(n) if not port_free(p)]
        if taken:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            busy.append(f"{n} ({', '.join(taken)} in use)")
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return InstanceLock(autopilot, n, path, fd)
    raise SitlError(f"no free {LABEL[autopilot]} instance among {', '.join(map(str, candidates))}: "
                    f"{'; '.join(busy)} (${ENV_INSTANCES} chooses others)")


def _loopback_udp_socket(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((LOOPBACK, port))
    except OSError as exc:
        s.close()
        raise SitlError(f"UDP {LOOPBACK}:{port} is not available ({exc.strerror or exc})") from None
    return s


# --- processes -------------------------------------------------------------------------------

def pid_alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc: kill(0) said it exists
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _last_lines(path: Path, n: int = 3) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no console output"
    return " | ".join(lines[-n:]) if lines else "no console output"


@dataclass
class SitlProcess:
    """A running (or stopped) SITL: what a client needs to talk to it and where it writes."""

    autopilot: Autopilot
    pid: int
    instance: int
    folder: Path  # its working folder (eeprom.bin / parameters, logs/)
    mavlink_port: int  # UDP port of 127.0.0.1 it sends its MAVLink to
    console_log: Path
    command: tuple[str, ...]
    binary: Path
    started_monotonic: float
    first_datagram_s: Optional[float] = None  # seconds after start
    exit_code: Optional[int] = None  # once stopped (None: killed by a signal we sent, or unknown)

    @property
    def url(self) -> str:
        """For ``offboard fly --url``: we listen where it sends."""
        return f"udpin://{LOOPBACK}:{self.mavlink_port}"

    @property
    def logs(self) -> Path:
        """Where the firmware writes its flight logs (ArduPilot ``logs/*.BIN``, PX4 ``log/DATE/*.ulg``)."""
        return self.folder / ("log" if self.autopilot == "px4" else "logs")

    def alive(self) -> bool:
        return pid_alive(self.pid)

    def copy_to(self, dst: Path) -> Path:
        """Copy its folder (console log, logs/ or PX4's log/, parameters) to ``dst`` (replaced if
        present), without what only points elsewhere: the links at its top (PX4's ``etc``) and
        the tree of links :func:`px4_tree` built (``.px4``)."""
        dst = Path(dst)
        if dst.exists():
            shutil.rmtree(dst)
        top = Path(self.folder)

        def ignore(folder: str, names: list[str]) -> list[str]:
            if Path(folder) != top:
                return []
            return [n for n in names if n == ".px4" or (top / n).is_symlink()]

        shutil.copytree(self.folder, dst, symlinks=True, ignore=ignore)
        return dst

    def remove_folder(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)

    def as_dict(self) -> dict:
        return {"autopilot": self.autopilot, "pid": self.pid, "instance": self.instance, "url": self.url,
                "folder": str(self.folder), "binary": str(self.binary), "command": list(self.command),
                "first_datagram_s": self.first_datagram_s, "exit_code": self.exit_code}


def _wait_datagram(sock: socket.socket, timeout_s: float, alive) -> Optional[float]:
    """Seconds until a datagram that starts like a MAVLink frame arrives (None: timeout or
    the process died)."""
    t0 = time.monotonic()
    sock.settimeout(0.1)
    while time.monotonic() - t0 < timeout_s:
        try:
            data = sock.recv(65535)
        except socket.timeout:
            if not alive():
                return None
            continue
        if data and data[0] in MAVLINK_MAGIC:
            return time.monotonic() - t0
    return None


def _fresh_folder(folder: Optional[Path], prefix: str) -> Path:
    if folder is None:
        return Path(tempfile.mkdtemp(prefix=prefix))
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise SitlError(f"{folder}: SITL folder must be new or empty (it keeps parameters in eeprom.bin)")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@dataclass(frozen=True)
class ArduPilotSitlConfig:
    binary: Path
    defaults: Optional[Path] = None  # parameter defaults; None: copter.parm beside the binary, if there
    model: str = "quad"
    home: str = ARDUPILOT_HOME
    speedup: float = 1.0
    instances: Optional[tuple[int, ...]] = None  # None: $OFFBOARD_SITL_INSTANCES or DEFAULT_INSTANCES
    extra_args: tuple[str, ...] = ()
    start_timeout_s: float = 15.0  # until its first MAVLink datagram
    stop_timeout_s: float = 5.0  # after SIGTERM, before SIGKILL
    folder: Optional[Path] = None  # None: a fresh temporary folder
    extra_defaults: tuple[Path, ...] = ()  # loaded after ``defaults`` (later files win)

    def defaults_file(self) -> Optional[Path]:
        if self.defaults is not None:
            return Path(self.defaults)
        beside = Path(self.binary).parent / "copter.parm"
        return beside if beside.is_file() else None


class _SitlBase:
    """Start/stop bookkeeping shared by the two firmwares; a context manager yielding the
    :class:`SitlProcess`, stopped on exit whatever happened."""

    autopilot: Autopilot
    proc: Optional[subprocess.Popen]

    def __init__(self) -> None:
        self.process: Optional[SitlProcess] = None
        self._lock: Optional[InstanceLock] = None
        self._console = None
        self.proc = None

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> SitlProcess:  # pragma: no cover - overridden
        raise NotImplementedError

    def _signal(self, sig: int) -> None:
        raise NotImplementedError

    def _gone(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the process to end (reaping it if it is our child)."""
        p = self.process
        if p is None:
            return True
        if self.proc is not None:
            try:
                self.proc.wait(timeout_s)
                return True
            except subprocess.TimeoutExpired:
                return False
        deadline = time.monotonic() + timeout_s
        while pid_alive(p.pid):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return True

    def stop(self) -> Optional[int]:
        """SIGTERM, then SIGKILL after ``stop_timeout_s``; its exit code when it is our child.
        Safe to call any number of times; releases the instance lock; leaves the folder."""
        p = self.process
        try:
            if p is not None and (self.proc is None or self.proc.poll() is None) and pid_alive(p.pid):
                self._signal(signal.SIGTERM)
                if not self._gone(self._stop_timeout()):
                    self._signal(signal.SIGKILL)
                    if not self._gone(5.0):
                        raise SitlError(f"{LABEL[self.autopilot]} pid {p.pid} did not end after SIGKILL")
            if self.proc is not None and p is not None:
                self.proc.poll()
                p.exit_code = self.proc.returncode
        finally:
            if self._console is not None:
                self._console.close()
                self._console = None
            if self._lock is not None:
                self._lock.release()
                self._lock = None
        return None if p is None else p.exit_code

    def _stop_timeout(self) -> float:
        return 5.0


class ArduPilotSitl(_SitlBase):
    """``arducopter`` on loopback (see the module docstring)."""

    autopilot: Autopilot = "ardupilot"

    def __init__(self, config: ArduPilotSitlConfig) -> None:
        super().__init__()
        self.config = config

    def _stop_timeout(self) -> float:
        return self.config.stop_timeout_s

    def command(self, instance: int, port: int) -> list[str]:
        c = self.config
        cmd = [str(c.binary), "--model", c.model, "--speedup", f"{c.speedup:g}", "-I", str(instance),
               "--home", c.home, "--serial0", f"udpclient:{LOOPBACK}:{port}"]
        files = [str(f) for f in (c.defaults_file(), *c.extra_defaults) if f is not None]
        if files:
            cmd += ["--defaults", ",".join(files)]
        return cmd + list(c.extra_args)

    def start(self, on_instance: Optional[Callable[[int], None]] = None) -> SitlProcess:
        """``on_instance(N)``: called with the instance number once it is claimed, before the
        binary starts (to start what listens on that instance's ports, e.g. a JSON physics
        on 9002 + 10 N); what it raises stops the start."""
        if self.process is not None:
            raise SitlError("SITL already started")
        c = self.config
        why = why_unusable(Path(c.binary))
        if why is not None:
            raise SitlNotFound(f"{LABEL['ardupilot']} binary {c.binary}: {why}")
        for defaults in (c.defaults_file(), *c.extra_defaults):
            if defaults is not None and not Path(defaults).is_file():
                raise SitlError(f"{defaults}: no such parameter defaults file")
        self._lock = claim_instance("ardupilot", c.instances)
        sock = None
        try:
            if on_instance is not None:
                on_instance(self._lock.instance)
            sock = _loopback_udp_socket()  # held until the first datagram: nobody else takes the port
            port = sock.getsockname()[1]
            folder = _fresh_folder(c.folder, f"offboard-sitl-ardupilot-I{self._lock.instance}-")
            console = folder / "arducopter.log"
            cmd = self.command(self._lock.instance, port)
            self._console = open(console, "wb")
            t0 = time.monotonic()
            try:
                self.proc = subprocess.Popen(cmd, cwd=folder, stdin=subprocess.DEVNULL, stdout=self._console,
                                             stderr=subprocess.STDOUT, start_new_session=True, close_fds=True)
            except OSError as exc:
                raise SitlError(f"cannot start {c.binary}: {exc.strerror or exc}") from None
            self.process = SitlProcess("ardupilot", self.proc.pid, self._lock.instance, folder, port, console,
                                       tuple(cmd), Path(c.binary), t0)
            first = _wait_datagram(sock, c.start_timeout_s, lambda: self.proc.poll() is None)
            if first is None:
                code = self.proc.poll()
                msg = (f"exited ({code}) before sending MAVLink" if code is not None
                       else f"sent no MAVLink to UDP {port} within {c.start_timeout_s:g} s")
                raise SitlError(f"{LABEL['ardupilot']} instance {self._lock.instance} {msg}: {_last_lines(console)}")
            self.process.first_datagram_s = round(first, 3)
            return self.process
        except BaseException:
            self.stop()
            raise
        finally:
            if sock is not None:
                sock.close()

    def _signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)


@dataclass(frozen=True)
class Px4SitlConfig:
    binary: Path  # .../px4/bin/px4; started through .../px4/run.sh
    instances: Optional[tuple[int, ...]] = None
    start_timeout_s: float = 20.0
    stop_timeout_s: float = 5.0
    folder: Optional[Path] = None


class Px4Sitl(_SitlBase):
    """PX4 SITL (SIH physics) through its ``run.sh WORKDIR INSTANCE``; ``px4`` runs in its own
    session (``setsid``), so it is stopped by signalling that process group (its id is the PID
    run.sh prints)."""

    autopilot: Autopilot = "px4"

    def __init__(self, config: Px4SitlConfig) -> None:
        super().__init__()
        self.config = config

    def _stop_timeout(self) -> float:
        return self.config.stop_timeout_s

    def start(self) -> SitlProcess:
        if self.process is not None:
            raise SitlError("SITL already started")
        c = self.config
        run_sh = px4_run_script(Path(c.binary))
        why = why_unusable(Path(c.binary)) or (None if run_sh.is_file() else f"no {run_sh}")
        if why is not None:
            raise SitlNotFound(f"{LABEL['px4']} binary {c.binary}: {why}")
        self._lock = claim_instance("px4", c.instances)
        n = self._lock.instance
        sock = None
        try:
            port = 14540 + n
            sock = _loopback_udp_socket(port)
            folder = _fresh_folder(c.folder, f"offboard-sitl-px4-I{n}-")
            cmd = ["bash", str(px4_tree(Path(c.binary), folder)), str(folder), str(n)]
            t0 = time.monotonic()
            try:
                out = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=10.0)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise SitlError(f"cannot start {run_sh}: {exc}") from None
            pid_text = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""
            if out.returncode != 0 or not pid_text.isdigit():
                raise SitlError(f"{run_sh} failed ({out.returncode}): {(out.stderr or out.stdout).strip()[-300:]}")
            self.process = SitlProcess("px4", int(pid_text), n, folder, port, folder / "px4.log", tuple(cmd),
                                       Path(c.binary), t0)
            first = _wait_datagram(sock, c.start_timeout_s, lambda: pid_alive(self.process.pid))
            if first is None:
                state = "exited" if not pid_alive(self.process.pid) else f"sent nothing to UDP {port}"
                raise SitlError(f"{LABEL['px4']} instance {n} {state} within {c.start_timeout_s:g} s: "
                                f"{_last_lines(self.process.console_log)}")
            self.process.first_datagram_s = round(first, 3)
            return self.process
        except BaseException:
            self.stop()
            raise
        finally:
            if sock is not None:
                sock.close()

    def _signal(self, sig: int) -> None:
        p = self.process
        if p is None:
            return
        try:
            os.killpg(p.pid, sig)  # setsid: its group id is its PID
        except ProcessLookupError:
            pass
        except PermissionError:
            os.kill(p.pid, sig)
