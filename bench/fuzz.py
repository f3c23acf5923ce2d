"""Fuzz the table emulator over a pty and over TCP against an oracle written from
docs/protocol.md (``scancell.hardware.conformance``, which does not use the
implementation), then burst lines at it from a host that never reads.

Per transport: ``--lines`` fuzzed lines (valid commands tagged and untagged, random
mutations of them, random bytes, LF-terminated and overlong lines), sent in windows
while the host reads; every reply is compared with the oracle's.  Prints crashes
(emulator thread dead or silent afterwards), wrong replies, lost replies (expected
but never received), the rate, and the worst window round trip beside the median.
The burst: ``--burst`` lines written without reading, then everything read: the
replies must be whole replies of the grammar, in order, and received + dropped
(the emulator's counter) = sent.

    .venv/bin/python bench/fuzz.py            # 100 000 lines per transport
    .venv/bin/python bench/fuzz.py --lines 20000 --burst 20000
"""

from __future__ import annotations

import argparse
import random
import socket
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from scancell.hardware.conformance import DocModel, matches  # noqa: E402
from scancell.hardware.emulator import TableEmulator  # noqa: E402

OPS = b"HLPRSA"


def fuzz_line(rng: random.Random) -> tuple[bytes, bytes]:
    """(body, terminator) of one random line; the generator knows the grammar's
    alphabet, not the implementation."""
    k = rng.random()
    op = bytes([rng.choice(OPS)])
    tag = b"" if rng.random() < 0.3 else b"#" + str(rng.choice([rng.randint(0, 255), rng.randint(0, 999)])).encode()
    if k < 0.45:
        if op in b"HL":
            body = op + tag
        else:
            mdeg = rng.choice([rng.randint(-1000, 1000), rng.randint(-200_000, 800_000),
                               rng.randint(-10**8, 10**8), 90_000, 90_001, 720_000, 720_001, 0])
            text = f"{'-' if mdeg < 0 else rng.choice(['', '+'])}{abs(mdeg) // 1000}"
            frac = f"{abs(mdeg) % 1000:03d}"[: rng.randint(0, 4)] if rng.random() < 0.9 else "0000"
            body = op + text.encode() + ((b"." + frac.encode()) if frac or rng.random() < 0.3 else b"") + tag
    elif k < 0.75:  # a mutation of a valid-looking line
        body = bytearray(op + str(rng.uniform(-1000, 1000))[:8].encode() + tag)
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(body) + 1)
            what = rng.random()
            if what < 0.4:
                body.insert(i, rng.choice(b"0123456789.+-#eE HLPRSAK?x\x00\xff"))
            elif what < 0.7 and body:
                del body[min(i, len(body) - 1)]
            elif body:
                body[min(i, len(body) - 1)] = rng.randrange(256)
        body = bytes(body)
    elif k < 0.9:
        body = bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
    else:
        body = bytes(rng.randrange(256) for _ in range(rng.randint(17, 300)))
    body = body.replace(b"\r", b"").replace(b"\n", b"")
    term = b"\n" if rng.random() < 0.03 else b"\r"
    return body, term


class _Pty:
    def __init__(self, url):
        import serial
        self.port = serial.serial_for_url(url, timeout=0.5)

    def write(self, data):
        self.port.write(data)

    def read(self):
        return self.port.read(max(1, self.port.in_waiting))

    def close(self):
        self.port.close()


class _Tcp:
    def __init__(self, url, rcvbuf: int | None = None):
        host, port = url[len("socket://"):].rsplit(":", 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf:  # a small receive window, like a slow host (set before connecting)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.connect((host, int(port)))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(0.5)

    def write(self, data):
        self.sock.sendall(data)

    def read(self):
        try:
            return self.sock.recv(65536)
        except socket.timeout:
            return b""

    def close(self):
        self.sock.close()


def fuzz(transport: str, n_lines: int, seed: int, window: int = 64) -> dict:
    rng = random.Random(seed)
    with TableEmulator(tcp_port=0 if transport == "tcp" else None) as emu:
        link = (_Tcp if transport == "tcp" else _Pty)(emu.url)
        model = DocModel(emu.sim.state.target_mdeg)
        wrong, lost, sent, answered = [], 0, 0, 0
        rtts = []
        buf = b""
        t0 = time.perf_counter()
        with tqdm(total=n_lines, desc=f"fuzz {transport}", unit="line", leave=False) as bar:
            while sent < n_lines:
                items = [fuzz_line(rng) for _ in range(min(window, n_lines - sent))]
                expected = [model.reply(body, term) for body, term in items]
                expected = [(b, e) for (b, _), e in zip(items, expected) if e is not None]
                tw = time.perf_counter()
                link.write(b"".join(body + term for body, term in items))
                deadline = time.monotonic() + 2.0
                while buf.count(b"\r") < len(expected) and time.monotonic() < deadline:
                    buf += link.read()
                rtts.append(time.perf_counter() - tw)
                lines = buf.split(b"\r")
                got, buf = lines[:len(expected)], b"\r".join(lines[len(expected):])
                lost += len(expected) - len(got)
                for (body, want), line in zip(expected, got):
                    answered += 1
                    if not matches(want, line):
                        wrong.append((body, want, line))
                sent += len(items)
                bar.update(len(items))
        wall = time.perf_counter() - t0
        extra = buf.count(b"\r")
        link.write(b"H#1\r")
        tail = b""
        deadline = time.monotonic() + 2.0
        while b"\r" not in tail and time.monotonic() < deadline:
            tail += link.read()
        alive = emu._thread is not None and emu._thread.is_alive() and tail.startswith(b"H")
        link.close()
    return dict(transport=transport, lines=sent, replies=answered, wrong=len(wrong), lost=lost, extra=extra,
                crashes=0 if alive else 1, wall=wall, rtt_median=float(np.median(rtts)),
                rtt_worst=float(np.max(rtts)), examples=wrong[:5])


def burst(transport: str, n_lines: int) -> dict:
    lines = [b"S%d.%03d#%d\r" % (1 + i % 89, i % 1000, i % 256) for i in range(n_lines)]
    with TableEmulator(tcp_port=0 if transport == "tcp" else None) as emu:
        link = _Tcp(emu.url, rcvbuf=4096) if transport == "tcp" else _Pty(emu.url)
        t0 = time.perf_counter()
        for i in range(0, n_lines, 1000):
            link.write(b"".join(lines[i:i + 1000]))
        deadline = time.monotonic() + 60.0
        while emu.commands < n_lines and time.monotonic() < deadline:
            time.sleep(0.02)
        wall = time.perf_counter() - t0
        got = b""
        while True:
            chunk = link.read()
            if not chunk:
                break
            got += chunk
        link.close()
        dropped = emu.dropped_replies
        handled = emu.commands
    replies = got.split(b"\r")
    fragment = replies[-1] != b""
    replies = replies[:-1]
    expected = iter(b"SK#%d" % (i % 256) for i in range(n_lines))
    in_order = all(any(r == e for e in expected) for r in replies)
    return dict(transport=transport, sent=n_lines, handled=handled, received=len(replies), dropped=dropped,
                fragments=int(fragment), in_order=in_order, whole=len(replies) + dropped == n_lines, wall=wall)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lines", type=int, default=100_000, help="fuzzed lines per transport (default %(default)s)")
    ap.add_argument("--burst", type=int, default=200_000, help="lines of the never-reading burst (default %(default)s)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    if args.lines < 1 or args.burst < 1:
        ap.error("--lines and --burst must be >= 1")
    bad = 0
    print("fuzz while the host reads (oracle: docs/protocol.md via scancell.hardware.conformance)")
    for i, transport in enumerate(("pty", "tcp")):
        r = fuzz(transport, args.lines, args.seed + i)
        print(f"  {transport}: {r['lines']} lines, {r['replies']} replies checked in {r['wall']:.1f} s "
              f"({r['lines'] / r['wall']:.0f} lines/s); crashes {r['crashes']}, wrong {r['wrong']}, "
              f"lost {r['lost']}, unexpected extra {r['extra']}; window of 64: median "
              f"{r['rtt_median'] * 1e3:.2f} ms, worst {r['rtt_worst'] * 1e3:.1f} ms")
        for ex in r["examples"]:
            print("    wrong:", ex)
        bad += r["crashes"] + r["wrong"] + r["lost"] + r["extra"]
    print("burst from a host that never reads, then reads everything")
    for transport in ("pty", "tcp"):
        b = burst(transport, args.burst)
        print(f"  {transport}: {b['sent']} lines sent in {b['wall']:.1f} s ({b['sent'] / b['wall']:.0f} lines/s), "
              f"{b['handled']} handled; {b['received']} whole replies read afterwards, {b['dropped']} dropped "
              f"whole (counted); fragments {b['fragments']}; received + dropped = sent: {b['whole']}; "
              f"in order: {b['in_order']}")
        bad += b["fragments"] + (not b["whole"]) + (not b["in_order"])
    print("result:", "OK" if bad == 0 else f"{bad} FAILURES")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
