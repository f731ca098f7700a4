"""Hosts made of Linux network namespaces, for the multi-host fault rig (``phasecat.testing.chaos``).

A :class:`Network` is one switch namespace holding a bridge, plus one namespace per host, each joined to
the bridge by a veth pair (``eth0`` in the host, ``v-<host>`` in the switch) with an address in a private
test subnet (``10.213.0.0/24`` by default).  Every name carries a run id (``pcchaos-<pid>x<hex>-<host>``),
so concurrent runs never collide, and :func:`remove_leftovers` deletes the namespaces of runs whose
process is gone (a crashed earlier run), with every process still inside them.

Faults, all on the switch side so the host sees nothing happen:

* :meth:`Network.partition` takes a host's port off the bridge: its packets go nowhere and its
  connections hang half-open until :meth:`Network.heal` puts the port back (no RST, no FIN);
* :meth:`Network.kill_host` sends SIGKILL to every process in a host's namespace;
* :meth:`Network.impair` routes a host's port through :mod:`phasecat.testing.netem`, a user-space relay
  that delays and drops Ethernet frames (for kernels built without ``sch_netem``, where ``tc qdisc …
  netem`` answers "Specified qdisc kind is unknown"); :meth:`Network.unimpair` wires it back.

Everything runs ``ip`` (iproute2) and needs root (CAP_NET_ADMIN, CAP_SYS_ADMIN).
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import secrets
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

PREFIX = "pcchaos"
CLONE_NEWNET = 0x40000000
SIOCETHTOOL = 0x8946
#: ETHTOOL_S{TXCSUM,SG,TSO,GSO,GRO}: checksums and segmentation in software, so a relayed frame is whole
_ETHTOOL_OFF = (0x17, 0x19, 0x1F, 0x24, 0x2C)
_libc = ctypes.CDLL(None, use_errno=True)


class NetnsError(RuntimeError):
    pass


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=False)
    if check and proc.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def available() -> str | None:
    """Why the rig cannot run here (not root, no ``ip``, no netns support), or None."""
    if os.geteuid() != 0:
        return "the namespace rig needs root (CAP_NET_ADMIN)"
    try:
        subprocess.run(["ip", "netns", "list"], capture_output=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"iproute2's `ip netns` does not work here: {exc}"
    return None


def _setns(fd: int) -> None:
    if _libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise NetnsError(f"setns: {os.strerror(err)}")


@contextlib.contextmanager
def entered(ns: str) -> Iterator[None]:
    """The calling thread in namespace ``ns`` for the block (sockets opened in it stay there)."""
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    target = os.open(f"/run/netns/{ns}", os.O_RDONLY)
    try:
        _setns(target)
        try:
            yield
        finally:
            _setns(own)
    finally:
        os.close(own)
        os.close(target)


def offloads_off(ifname: str) -> None:
    """``ethtool -K IF tx off sg off tso off gso off gro off`` in the calling thread's namespace."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for cmd in _ETHTOOL_OFF:
            value = ctypes.create_string_buffer(struct.pack("II", cmd, 0))
            ifreq = struct.pack("16sP", ifname.encode(), ctypes.addressof(value)) + b"\0" * 16
            with contextlib.suppress(OSError):  # a feature the device does not have
                fcntl.ioctl(s.fileno(), SIOCETHTOOL, ifreq)


def namespace_pids(ns: str) -> list[int]:
    out = ip("netns", "pids", ns, check=False).stdout
    return [int(x) for x in out.split() if x.isdigit()]


def _kill_all(ns: str, sig: int = signal.SIGKILL) -> int:
    """Signal every process of ``ns``, a bounded number of rounds (a dying process may fork no more)."""
    killed = 0
    for _ in range(20):
        pids = [p for p in namespace_pids(ns) if p != os.getpid()]
        if not pids:
            break
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
                killed += 1
        time.sleep(0.1)
    return killed


def _pid_alive(pid: int) -> bool:
    """Running (a zombie, dead but not yet reaped by its parent, is not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _dead_run(name: str, prefix: str) -> bool:
    """Whether ``name`` (``PREFIX-<pid>x<hex>…``) belongs to a run whose driver process is gone."""
    run = name[len(prefix) + 1:].split("-")[0].split("/")[0]
    pid = run.split("x")[0]
    return not (pid.isdigit() and (int(pid) == os.getpid() or _pid_alive(int(pid))))


def remove_leftovers(prefix: str = PREFIX) -> list[str]:
    """Delete the namespaces (killing their processes), tmpfs mounts and folders of earlier runs whose
    driver process is gone; runs in progress are left alone."""
    removed = []
    for line in ip("netns", "list", check=False).stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        if name.startswith(prefix + "-") and _dead_run(name, prefix):
            _kill_all(name)
            ip("netns", "del", name, check=False)
            removed.append(name)
    tmp = Path(tempfile.gettempdir())
    mounts = [ln.split()[1] for ln in Path("/proc/mounts").read_text().splitlines() if len(ln.split()) > 1]
    for folder in sorted(tmp.glob(prefix + "-*")):
        if not _dead_run(folder.name, prefix):
            continue
        for m in sorted((m for m in mounts if m.startswith(str(folder) + "/")), key=len, reverse=True):
            subprocess.run(["umount", "-l", m], capture_output=True, timeout=30, check=False)
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(str(folder))
    return removed


@dataclass
class Host:
    name: str
    ns: str
    address: str
    port: str  # the switch-side veth


@dataclass
class Network:
    """A bridge and hosts on it; ``up()`` builds them, ``down()`` removes them (idempotent)."""

    hosts: dict[str, int]  # host name → last octet
    subnet: str = "10.213.0"
    prefix: str = PREFIX
    run_id: str = field(default_factory=lambda: f"{os.getpid()}x{secrets.token_hex(3)}")
    members: dict[str, Host] = field(default_factory=dict)
    relays: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    _created: list[str] = field(default_factory=list)

    @property
    def switch(self) -> str:
        return f"{self.prefix}-{self.run_id}-sw"

    def ns(self, host: str) -> str:
        return self.members[host].ns

    def address(self, host: str) -> str:
        return self.members[host].address

    def up(self) -> Network:
        ip("netns", "add", self.switch)
        self._created.append(self.switch)
        ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        ip("-n", self.switch, "link", "set", "br0", "up")
        ip("-n", self.switch, "link", "set", "lo", "up")
        for name, octet in self.hosts.items():
            ns = f"{self.prefix}-{self.run_id}-{name}"
            ip("netns", "add", ns)
            self._created.append(ns)
            port = f"v-{name}"[:15]
            ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "addr", "add", f"{self.subnet}.{octet}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            with entered(ns):
                offloads_off("eth0")
            with entered(self.switch):
                offloads_off(port)
            self.members[name] = Host(name, ns, f"{self.subnet}.{octet}", port)
        return self

    def exec_argv(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]

    # -- faults

    def partition(self, host: str) -> None:
        ip("-n", self.switch, "link", "set", self.members[host].port, "nomaster")

    def heal(self, host: str) -> None:
        ip("-n", self.switch, "link", "set", self.members[host].port, "master", "br0")

    def kill_host(self, host: str) -> int:
        """SIGKILL every process of the host; returns how many signals went out."""
        return _kill_all(self.ns(host))

    def impair(self, host: str, *, delay_ms: float, loss: float, seed: int, duration_s: float,
               log: Path | None = None) -> None:
        """The host's frames towards the bridge delayed by ``delay_ms`` and dropped with probability ``loss``
        (what ``tc qdisc add dev eth0 root netem delay …ms loss …%`` in the host does), for at most
        ``duration_s``."""
        port = self.members[host].port
        relay_end, bridge_end = f"r-{host}"[:15], f"b-{host}"[:15]
        sw = self.switch
        ip("-n", sw, "link", "add", relay_end, "type", "veth", "peer", "name", bridge_end)
        with entered(sw):
            offloads_off(relay_end)
            offloads_off(bridge_end)
        ip("-n", sw, "link", "set", relay_end, "up")
        ip("-n", sw, "link", "set", bridge_end, "master", "br0", "up")
        ip("-n", sw, "link", "set", port, "nomaster")
        argv = [sys.executable, "-m", "phasecat.testing.netem", "--host-side", port, "--bridge-side", relay_end,
                "--delay-ms", str(delay_ms), "--loss", str(loss), "--seed", str(seed), "--duration-s",
                str(duration_s)]
        with open(log or os.devnull, "ab") as out:
            self.relays[host] = subprocess.Popen(["ip", "netns", "exec", sw, *argv], start_new_session=True,
                                                 env=_relay_env(), stdout=out, stderr=subprocess.STDOUT)

    def unimpair(self, host: str) -> None:
        relay = self.relays.pop(host, None)
        if relay is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(relay.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            relay.wait(10)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(relay.pid, signal.SIGKILL)
        sw = self.switch
        ip("-n", sw, "link", "set", self.members[host].port, "master", "br0")
        ip("-n", sw, "link", "del", f"r-{host}"[:15], check=False)

    def down(self) -> None:
        for host in list(self.relays):
            with contextlib.suppress(NetnsError):
                self.unimpair(host)
        for ns in reversed(self._created):
            _kill_all(ns)
            ip("netns", "del", ns, check=False)
        self._created.clear()


def _relay_env() -> dict[str, str]:
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    return env
