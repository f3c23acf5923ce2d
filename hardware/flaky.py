"""A flaky line between a host and a table device: a fault-injecting proxy on a pty.

``FlakyLink(device_url)`` opens the device (a pty/device path or ``socket://``),
creates a new pseudo-terminal and forwards bytes both ways; hosts open
``link.url``.  Commands (host -> device) pass unchanged.  Replies (device -> host)
are cut at their terminator (CR: the framing, nothing else of the protocol is known
here) and each suffers at most one fault, drawn from a seeded generator:

- ``late``: delivered after a random delay (later replies overtake it);
- ``duplicate``: delivered twice;
- ``drop``: not delivered;
- ``garbage``: replaced by random bytes (a CR-terminated line of noise);
- ``noise``: random bytes (no terminator) inserted before it, so it arrives merged.

``transcript`` pairs every command line the device received with the reply the
device really gave (before any fault): the truth a test checks a host's results
against.  The device answers every non-empty line exactly once, in order, so the
i-th non-empty command line owns the i-th reply.
"""

from __future__ import annotations

import heapq
import os
import random
import re
import selectors
import socket
import threading
import time
import tty

FAULTS = ("late", "duplicate", "drop", "garbage", "noise")


class FlakyLink:
    def __init__(self, device_url: str, *, seed: int = 0, late: float = 0.0, duplicate: float = 0.0,
                 drop: float = 0.0, garbage: float = 0.0, noise: float = 0.0,
                 late_s: tuple[float, float] = (0.1, 0.4)):
        self.rates = {"late": late, "duplicate": duplicate, "drop": drop, "garbage": garbage, "noise": noise}
        if sum(self.rates.values()) > 1.0 or min(self.rates.values()) < 0.0:
            raise ValueError(f"fault rates must be >= 0 and sum to <= 1, got {self.rates}")
        self.late_s = late_s
        self._rng = random.Random(seed)
        self.counts = dict.fromkeys(FAULTS + ("passed",), 0)
        self.commands: list[bytes] = []  # non-empty command lines the device received
        self.replies: list[bytes] = []  # the device's true replies, in order
        self._cmd_buf = b""
        self._reply_buf = b""
        self._late: list[tuple[float, int, bytes]] = []
        self._seq = 0
        m = re.match(r"socket://([^:/]+):(\d+)", device_url)
        if m:
            self._sock = socket.create_connection((m.group(1), int(m.group(2))))
            self._sock.setblocking(False)
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._dev = self._sock.fileno()
        else:
            self._sock = None
            self._dev = os.open(device_url, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(self._dev)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.url = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flaky-link", daemon=True)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ api
    def start(self) -> "FlakyLink":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self._sock is not None:
            self._sock.close()
        else:
            os.close(self._dev)

    def __enter__(self) -> "FlakyLink":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def transcript(self) -> list[tuple[bytes, bytes | None]]:
        """(command line, true reply or None if not yet received), in order."""
        with self._lock:
            return [(c, self.replies[i] if i < len(self.replies) else None) for i, c in enumerate(self.commands)]

    # ----------------------------------------------------------------- loop
    def _write(self, fd: int, data: bytes) -> None:
        while data:
            try:
                n = os.write(fd, data)
                data = data[n:]
            except BlockingIOError:
                time.sleep(0.0005)

    def _from_host(self, data: bytes) -> None:
        self._write(self._dev, data)
        buf = self._cmd_buf + data
        *lines, self._cmd_buf = buf.split(b"\r")
        with self._lock:
            self.commands += [line for line in lines if line]

    def _from_device(self, data: bytes) -> None:
        buf = self._reply_buf + data
        *lines, self._reply_buf = buf.split(b"\r")
        for line in lines:
            with self._lock:
                self.replies.append(line)
            self._deliver(line + b"\r")

    def _deliver(self, reply: bytes) -> None:
        rng = self._rng
        u = rng.random()
        fault = "passed"
        acc = 0.0
        for name in FAULTS:
            acc += self.rates[name]
            if u < acc:
                fault = name
                break
        self.counts[fault] += 1
        if fault == "passed":
            self._write(self._master, reply)
        elif fault == "duplicate":
            self._write(self._master, reply + reply)
        elif fault == "late":
            self._seq += 1
            heapq.heappush(self._late, (time.monotonic() + rng.uniform(*self.late_s), self._seq, reply))
        elif fault == "garbage":
            self._write(self._master, bytes(rng.randrange(256) for _ in range(rng.randint(1, 20))) + b"\r")
        elif fault == "noise":
            junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8))).replace(b"\r", b"")
            self._write(self._master, junk + reply)
        # drop: nothing

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._master, selectors.EVENT_READ, "host")
        sel.register(self._dev, selectors.EVENT_READ, "device")
        try:
            while not self._stop.is_set():
                wait = 0.01
                if self._late:
                    wait = max(0.0, min(wait, self._late[0][0] - time.monotonic()))
                for key, _ in sel.select(wait):
                    fd = key.fd
                    try:
                        data = os.read(fd, 4096)
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        data = b""  # pty without a host yet (EIO): nothing to forward
                    if not data:
                        if key.data == "device":
                            return  # the device went away
                        time.sleep(0.001)
                        continue
                    if key.data == "host":
                        self._from_host(data)
                    else:
                        self._from_device(data)
                now = time.monotonic()
                while self._late and self._late[0][0] <= now:
                    self._write(self._master, heapq.heappop(self._late)[2])
        finally:
            sel.close()
