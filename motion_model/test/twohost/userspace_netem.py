"""A network link with delay and loss in user space: two TUN devices and a forwarder between.

What ``tc qdisc add dev X root netem delay 5ms loss 1%`` does, for kernels built without
``sch_netem`` (CONFIG_NET_SCH_NETEM unset, no modules: the VMs this project's CI runs on).
Every IP packet written to one device comes out of the other after ``--delay-ms``, unless it
is dropped, at random with probability ``--loss`` (seeded), in both directions, or, with
``--no-multicast``, because it is multicast (a network that does not carry it, such as many
Wi-Fi and routed networks: DDS must then discover its peers by unicast). The order is kept,
as netem keeps it with a constant delay.

Run as root in a network namespace of its own; it creates the two devices (``--names A B``),
prints ``ready`` and forwards until SIGINT or SIGTERM, then writes what it did (packets and
bytes per direction, drops, and how late the forwarding ran behind the delay asked for: the
machine's share of the link's delay) as JSON to ``--stats``. Move the devices into the hosts'
namespaces (``ip link set A netns ...``) and give them addresses there; a packet that meets a
device not up yet is dropped as a wire would drop it.
"""

import argparse
import collections
import fcntl
import json
import os
import random
import select
import signal
import struct
import sys
import time

TUNSETIFF = 0x400454ca
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000


def open_tun(name):
    """Create the TUN device `name` (IP packets, no header); return its file descriptor."""
    fd = os.open('/dev/net/tun', os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack('16sH', name.encode(), IFF_TUN | IFF_NO_PI))
    os.set_blocking(fd, False)
    return fd


def is_multicast(packet):
    """Return whether `packet` is an IPv4 packet to a multicast group (224.0.0.0/4)."""
    return len(packet) >= 20 and packet[0] >> 4 == 4 and 224 <= packet[16] <= 239


def percentile(values, q):
    """Return the `q` quantile (0..1) of `values` (nearest rank); None when empty."""
    if not values:
        return None
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main(argv=None):
    """Forward between the two devices until a signal; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--names', nargs=2, required=True, metavar=('A', 'B'))
    parser.add_argument('--delay-ms', type=float, default=0.0)
    parser.add_argument('--loss', type=float, default=0.0, help='drop probability, 0..1')
    parser.add_argument('--no-multicast', action='store_true')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--stats', required=True, help='JSON file written at the end')
    args = parser.parse_args(argv)
    if not 0.0 <= args.loss < 1.0 or args.delay_ms < 0.0:
        parser.error('--loss must be in [0, 1), --delay-ms >= 0')
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    fds = [open_tun(name) for name in args.names]
    peer = {fds[0]: fds[1], fds[1]: fds[0]}
    label = {fds[0]: f'{args.names[0]}->{args.names[1]}',
             fds[1]: f'{args.names[1]}->{args.names[0]}'}
    stats = {key: {'packets': 0, 'bytes': 0, 'lost': 0, 'multicast_dropped': 0,
                   'not_delivered': 0} for key in label.values()}
    rng = random.Random(args.seed)
    delay = args.delay_ms * 1e-3
    queue = collections.deque()     # (due [s], destination, packet): a constant delay keeps order
    late = []                       # how far behind its due time each packet went out [s]
    print('ready', flush=True)
    while not stop:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            due, destination, packet = queue.popleft()
            try:
                os.write(destination, packet)
                late.append(now - due)
            except OSError:     # the device is not up (yet): the packet is lost on the wire
                stats[label[peer[destination]]]['not_delivered'] += 1
        timeout = 0.2 if not queue else max(0.0, queue[0][0] - time.monotonic())
        try:
            readable, _, _ = select.select(fds, [], [], timeout)
        except InterruptedError:
            continue
        for fd in readable:
            while True:
                try:
                    packet = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:     # the device went away with its namespace
                    stop.append(True)
                    break
                entry = stats[label[fd]]
                entry['packets'] += 1
                entry['bytes'] += len(packet)
                if args.no_multicast and is_multicast(packet):
                    entry['multicast_dropped'] += 1
                elif args.loss and rng.random() < args.loss:
                    entry['lost'] += 1
                else:
                    queue.append((time.monotonic() + delay, peer[fd], packet))
    summary = {'delay_ms': args.delay_ms, 'loss': args.loss, 'no_multicast': args.no_multicast,
               'directions': stats, 'forwarded': len(late),
               'late_ms': {name: None if value is None else round(value * 1e3, 3)
                           for name, value in (('median', percentile(late, 0.5)),
                                               ('p99', percentile(late, 0.99)),
                                               ('max', max(late) if late else None))}}
    with open(args.stats, 'w') as out:
        json.dump(summary, out, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
