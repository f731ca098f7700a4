"""A user-space network emulator between two interfaces: delay and loss for kernels without ``sch_netem``.

    python -m phasecat.testing.netem --host-side v-w1 --bridge-side r-w1 --delay-ms 200 --loss 0.05

Every Ethernet frame that arrives on ``--host-side`` (sent by the host) is dropped with probability
``--loss`` or sent out of ``--bridge-side`` ``--delay-ms`` later, in order; frames the other way pass
through at once — the behaviour of ``tc qdisc add dev eth0 root netem delay 200ms loss 5%`` on the host's
interface.  Both interfaces need their offloads off (whole frames with their checksums:
:func:`phasecat.testing.netns.offloads_off`).  It stops on SIGTERM or after ``--duration-s``.
"""

from __future__ import annotations

import argparse
import collections
import random
import select
import signal
import socket
import time

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4


def _open(ifname: str) -> socket.socket:
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    s.bind((ifname, 0))
    s.setblocking(False)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    return s


def relay(host_side: str, bridge_side: str, *, delay_s: float, loss: float, seed: int, duration_s: float) -> dict[str, int]:
    a, b = _open(host_side), _open(bridge_side)
    rng = random.Random(seed)
    queue: collections.deque[tuple[float, bytes]] = collections.deque()
    counts = {"relayed": 0, "dropped": 0, "returned": 0}
    stop = False

    def on_term(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    deadline = time.monotonic() + duration_s
    while not stop and time.monotonic() < deadline:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, frame = queue.popleft()
            try:
                b.send(frame)
                counts["relayed"] += 1
            except OSError:  # a full transmit queue: lost, as on a wire
                counts["dropped"] += 1
        wait = max(0.0, min(0.05, queue[0][0] - now)) if queue else 0.05
        ready, _, _ = select.select([a, b], [], [], wait)
        for s in ready:
            for _ in range(256):  # bounded burst per socket and turn
                try:
                    frame, addr = s.recvfrom(65535)
                except BlockingIOError:
                    break
                if addr[2] == PACKET_OUTGOING:
                    continue  # our own transmission, seen on the way out
                if s is a:
                    if rng.random() < loss:
                        counts["dropped"] += 1
                    else:
                        queue.append((time.monotonic() + delay_s, frame))
                else:
                    try:
                        a.send(frame)
                        counts["returned"] += 1
                    except OSError:
                        counts["dropped"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--host-side", required=True)
    p.add_argument("--bridge-side", required=True)
    p.add_argument("--delay-ms", type=float, default=200.0)
    p.add_argument("--loss", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration-s", type=float, default=600.0)
    args = p.parse_args(argv)
    counts = relay(args.host_side, args.bridge_side, delay_s=args.delay_ms / 1000.0, loss=args.loss, seed=args.seed,
                   duration_s=args.duration_s)
    print(" ".join(f"{k}={v}" for k, v in counts.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
