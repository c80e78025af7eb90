"""A lab of hosts on one machine: network namespaces on a bridge, for multi-host tests.

``Rig(["router", "station", "rl", "monitor"])`` makes one namespace per host, each with a
veth pair whose other end joins a bridge in a namespace of its own (the lab's switch), and
gives host ``i`` the address ``10.77.0.(10 + i)/24``: every host reaches every other, and
nothing outside the rig reaches them (the addresses exist only inside the namespaces).
``run(host, argv)`` starts a process inside a host; ``cut(host)`` / ``mend(host)`` take its
link down and up (a partition). ``close()`` ends the processes and deletes the namespaces
(the veths go with them). Needs root and ``ip``; :func:`available` says why not otherwise.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from typing import Any

from tests.support import REPO, python_env

SUBNET = "10.77.0"


def available() -> str:
    """"" if network namespaces can be made here, else why not."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"mxprobe{os.getpid() % 100000}"
    out = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if out.returncode != 0:
        return f"cannot make a network namespace: {out.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def _ip(*args: str) -> None:
    out = subprocess.run(["ip", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")


class Rig:
    def __init__(self, hosts: list[str]) -> None:
        self.tag = f"mx{os.getpid() % 100000}"
        self.hosts = list(hosts)
        self.switch = f"{self.tag}sw"
        self.procs: list[subprocess.Popen[Any]] = []
        self.made: list[str] = []

    def ns(self, host: str) -> str:
        return f"{self.tag}{host[:6]}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{10 + self.hosts.index(host)}"

    def up(self) -> Rig:
        try:
            _ip("netns", "add", self.switch)
            self.made.append(self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for i, host in enumerate(self.hosts):
                ns = self.ns(host)
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
                # the host's end is named eth0 inside its namespace; the switch's end p<i>
                host_end, switch_end = f"{self.tag}h{i}", f"{self.tag}s{i}"
                _ip("link", "add", host_end, "type", "veth", "peer", "name", switch_end)
                _ip("link", "set", host_end, "netns", ns, "name", "eth0")
                _ip("link", "set", switch_end, "netns", self.switch, "name", f"p{i}")
                _ip("-n", self.switch, "link", "set", f"p{i}", "master", "br0")
                _ip("-n", self.switch, "link", "set", f"p{i}", "up")
                _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
        except BaseException:
            self.close()
            raise
        return self

    def run(self, host: str, argv: list[str], **popen: Any) -> subprocess.Popen[Any]:
        """``argv`` inside ``host``'s namespace, this repository importable."""
        proc = subprocess.Popen(
            ["ip", "netns", "exec", self.ns(host), *argv],
            env=python_env(), cwd=REPO, **popen,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def cut(self, host: str) -> None:
        _ip("-n", self.switch, "link", "set", f"p{self.hosts.index(host)}", "down")

    def mend(self, host: str) -> None:
        _ip("-n", self.switch, "link", "set", f"p{self.hosts.index(host)}", "up")

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self.made.clear()

    def __enter__(self) -> Rig:
        return self.up()

    def __exit__(self, *_: object) -> None:
        self.close()
