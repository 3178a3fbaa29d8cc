"""Two hosts on one machine: network namespaces joined by a link, so DDS crosses a network.

Each host is a network namespace with only its loopback and its end of the link, at
10.77.0.1/30 (the sensing PC) and 10.77.0.2/30 (the robot PC): nothing outside the two
namespaces is addressed, and nothing is created in the machine's own namespace. The link is

- ``veth``: a veth pair, the kernel's virtual cable (multicast works over it, as on one switch);
- ``netem``: two TUN devices with :mod:`userspace_netem` forwarding between them, from a third
  namespace, with a delay and a loss rate (this machine's kernel has no ``sch_netem``, so
  ``tc qdisc ... netem`` cannot be used here), and no multicast (turning multicast off on a
  veth with ``ip link set ... multicast off`` does not stop DDS's multicast discovery: tried).

A node runs on a host with ``ip netns exec NS`` before its command (:meth:`TwoHosts.prefix`)
and :meth:`TwoHosts.ros_env` in its environment, which sets how the hosts discover each other:

- ``SUBNET`` or ``LOCALHOST`` as ``ROS_AUTOMATIC_DISCOVERY_RANGE``, with the other host's
  address in ``ROS_STATIC_PEERS``. LOCALHOST alone keeps discovery on the loopback, where the
  other host is not; with the peer listed, the two hosts find each other by unicast and nothing
  else on the network is asked. SUBNET adds multicast discovery, where the network carries it;
- ``server``: a Fast DDS Discovery Server at :data:`DISCOVERY_SERVER` (the sensing PC), which
  the test starts (``fastdds discovery``), in ``ROS_DISCOVERY_SERVER``.

Namespaces are named after the pid (``mm<pid><tag>...``), so that runs never share one;
:meth:`TwoHosts.close` deletes them, and a new set-up deletes those of runs that died.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import select
import signal
import subprocess
import sys
import time
from typing import Any, Dict, List

__all__ = ['TwoHosts', 'NetnsError', 'SENSING', 'ROBOT', 'ADDRESSES', 'DISCOVERY_SERVER',
           'REQUIRE_VARIABLE']

SENSING, ROBOT = 'sensing', 'robot'
ADDRESSES = {SENSING: '10.77.0.1', ROBOT: '10.77.0.2'}
#: Where the Discovery Server listens (UDP), on the sensing PC.
DISCOVERY_SERVER = f'{ADDRESSES[SENSING]}:11811'
#: Set to 1 (CI) to fail instead of skipping where namespaces cannot be made.
REQUIRE_VARIABLE = 'MOTION_MODEL_REQUIRE_NETNS'
_NAME = re.compile(r'^mm(\d+)[a-z]+$')
_NETEM = pathlib.Path(__file__).with_name('userspace_netem.py')


class NetnsError(RuntimeError):
    """The namespaces or the link could not be made."""


def _ip(*args: str) -> str:
    """Run ``ip ARGS``; return its output, raise NetnsError naming the command on failure."""
    try:
        run = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise NetnsError(f'`ip {" ".join(args)}`: {error}') from None
    if run.returncode != 0:
        raise NetnsError(f'`ip {" ".join(args)}` failed ({run.returncode}): '
                         f'{run.stderr.strip()}')
    return run.stdout


def _alive(pid: int) -> bool:
    """Return whether process `pid` runs (a zombie does not)."""
    try:
        state = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != 'Z'


def _delete(name: str) -> None:
    """Delete namespace `name` and end what still runs in it (this helper's nodes only)."""
    pids = subprocess.run(['ip', 'netns', 'pids', name], capture_output=True, text=True,
                          timeout=20).stdout.split()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    deadline = time.monotonic() + 5.0
    while pids and time.monotonic() < deadline and any(_alive(int(p)) for p in pids):
        time.sleep(0.05)
    subprocess.run(['ip', 'netns', 'delete', name], capture_output=True, timeout=20)


def _delete_stale() -> None:
    """Delete the namespaces of runs whose process is gone (a run killed before its cleanup).

    Their nodes, in sessions of their own, may have outlived it: they go too.
    """
    try:
        names = [line.split()[0] for line in _ip('netns', 'list').splitlines() if line.strip()]
    except NetnsError:
        return
    for name in names:
        match = _NAME.match(name)
        if match and not _alive(int(match.group(1))):
            _delete(name)


class TwoHosts:
    """The sensing PC and the robot PC as network namespaces joined by `link`.

    Parameters
    ----------
    tag : str
        Lower-case letters that tell this run's set-ups apart (in the namespace names).
    link : {'veth', 'netem'}
        The kernel's veth pair, or the user-space link with `delay_s` and `loss`.
    log_dir : pathlib.Path
        Where the user-space link writes its output and its statistics.
    delay_s : float
        One-way delay of the netem link, each direction [s].
    loss : float
        Probability that the netem link drops a packet, each direction.
    seed : int
        Seed of the netem link's drops.
    discovery : {'SUBNET', 'LOCALHOST', 'server'}
        How the hosts' nodes discover each other (see the module's docstring).

    Use as a context manager (made on entry, deleted on exit, also when the body fails).
    """

    def __init__(self, tag: str, link: str, log_dir: pathlib.Path, delay_s: float = 0.0,
                 loss: float = 0.0, seed: int = 0, discovery: str = 'SUBNET') -> None:
        if link not in ('veth', 'netem'):
            raise ValueError(f"link {link!r}: expected 'veth' or 'netem'")
        if discovery not in ('SUBNET', 'LOCALHOST', 'server'):
            raise ValueError(f"discovery {discovery!r}: expected 'SUBNET', 'LOCALHOST' or "
                             "'server'")
        self.discovery = discovery
        if not re.fullmatch('[a-z]{1,4}', tag):
            raise ValueError(f'tag {tag!r}: expected 1-4 lower-case letters')
        base = f'mm{os.getpid()}{tag}'
        self.link = link
        self.namespaces = {SENSING: base + 's', ROBOT: base + 'r'}
        self.wire = base + 'w'      # the netem link's forwarder
        self.interfaces = {SENSING: base + 's0', ROBOT: base + 'r0'}
        self.log_dir = pathlib.Path(log_dir)
        self.delay_s, self.loss, self.seed = delay_s, loss, seed
        self.stats_path = self.log_dir / f'{base}_link.json'
        self._forwarder: subprocess.Popen[bytes] | None = None
        self._made: List[str] = []

    # -- set-up ----------------------------------------------------------------------------
    def __enter__(self) -> TwoHosts:
        try:
            self.make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def make(self) -> None:
        """Create the namespaces and the link, and give the hosts their addresses."""
        if os.geteuid() != 0:
            raise NetnsError('network namespaces need root (ip netns add)')
        _delete_stale()
        for host in (SENSING, ROBOT):
            self._add_namespace(self.namespaces[host])
        if self.link == 'veth':
            _ip('link', 'add', 'name', self.interfaces[SENSING], 'netns',
                self.namespaces[SENSING], 'type', 'veth', 'peer', 'name',
                self.interfaces[ROBOT], 'netns', self.namespaces[ROBOT])
        else:
            self._start_forwarder()
        for host in (SENSING, ROBOT):
            ns, dev = self.namespaces[host], self.interfaces[host]
            _ip('-n', ns, 'address', 'add', f'{ADDRESSES[host]}/30', 'dev', dev)
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', ns, 'link', 'set', dev, 'up')

    def _add_namespace(self, name: str) -> None:
        _ip('netns', 'add', name)
        self._made.append(name)

    def _start_forwarder(self) -> None:
        if not os.path.exists('/dev/net/tun'):
            raise NetnsError('/dev/net/tun is missing: the netem link needs TUN devices')
        self._add_namespace(self.wire)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f'{self.wire}_link.log', 'wb')
        self._forwarder = subprocess.Popen(
            ['ip', 'netns', 'exec', self.wire, sys.executable, str(_NETEM),
             '--names', self.interfaces[SENSING], self.interfaces[ROBOT],
             '--delay-ms', str(self.delay_s * 1e3), '--loss', str(self.loss),
             '--seed', str(self.seed), '--no-multicast', '--stats', str(self.stats_path)],
            stdout=subprocess.PIPE, stderr=log, start_new_session=True)
        log.close()
        assert self._forwarder.stdout is not None
        ready, _, _ = select.select([self._forwarder.stdout], [], [], 20.0)
        line = self._forwarder.stdout.readline() if ready else b''
        if line.strip() != b'ready':
            raise NetnsError(f'the user-space link did not start: {line!r}; see '
                             f'{self.log_dir / (self.wire + "_link.log")}')
        for host in (SENSING, ROBOT):
            _ip('-n', self.wire, 'link', 'set', self.interfaces[host], 'netns',
                self.namespaces[host])

    # -- use -------------------------------------------------------------------------------
    def prefix(self, host: str) -> List[str]:
        """Return the command prefix that runs a program on `host`."""
        return ['ip', 'netns', 'exec', self.namespaces[host]]

    def ros_env(self, host: str) -> Dict[str, str]:
        """Return the DDS settings of a ROS process on `host` (see the module's docstring)."""
        if self.discovery == 'server':
            return {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                    'ROS_DISCOVERY_SERVER': DISCOVERY_SERVER}
        peer = ADDRESSES[ROBOT if host == SENSING else SENSING]
        return {'ROS_AUTOMATIC_DISCOVERY_RANGE': self.discovery, 'ROS_STATIC_PEERS': peer}

    def counters(self, host: str) -> Dict[str, int]:
        """Return the bytes and packets `host` sent and received on its end of the link."""
        data = json.loads(_ip('-n', self.namespaces[host], '-s', '-j', 'link', 'show', 'dev',
                              self.interfaces[host]))
        stats = data[0]['stats64']
        return {'tx_bytes': stats['tx']['bytes'], 'tx_packets': stats['tx']['packets'],
                'rx_bytes': stats['rx']['bytes'], 'rx_packets': stats['rx']['packets']}

    def link_stats(self) -> Dict[str, Any] | None:
        """Return what the netem link did (after :meth:`close`); None for the veth pair."""
        if self.link != 'netem' or not self.stats_path.exists():
            return None
        return dict(json.loads(self.stats_path.read_text()))

    # -- clean-up --------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the link and delete the namespaces; end what still runs in them (ours)."""
        forwarder, self._forwarder = self._forwarder, None
        if forwarder is not None:
            try:
                os.killpg(forwarder.pid, signal.SIGINT)
                forwarder.wait(10.0)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                forwarder.kill()
                forwarder.wait(5.0)
            if forwarder.stdout is not None:
                forwarder.stdout.close()
        for name in reversed(self._made):
            _delete(name)   # and a node a failed test left running in it
        self._made.clear()
