"""The table as a device: :class:`TableSim` in real time behind a pty or TCP port.

One thread runs a ``selectors`` loop (epoll: any descriptor number, where select()
stops at 1024): it keeps the simulation at wall-clock time (waking at least every
``poll_s``), feeds received bytes to the protocol parser, executes each command at
the instant it arrived and writes the reply (``docs/protocol.md``, version 2) at once.  The sync trigger
comes from outside the protocol, as on the hardware: ``trigger_hz`` (a periodic
probe) and :meth:`TableEmulator.trigger` (in-process).
"""

from __future__ import annotations

import collections
import os
import selectors
import socket
import sys
import threading
import time
import tty

from . import protocol as pr
from .firmware import TableSim
from .table_params import TableParams

OUT_CAP = 1 << 16  # bytes of replies queued for a host that does not read
_MAX_LAG = 0.25  # s; a sim further behind the wall clock skips time (process stalled)


class _Link:
    """One byte stream to a host: a parser and a queue of whole replies.

    ``out`` holds complete reply lines; the first may be partly written
    (``sent`` bytes of it).  When more than ``OUT_CAP`` bytes wait, the oldest
    replies not yet started are dropped whole and counted, so a host that resumes
    reading never sees a fragment, and sees the newest replies."""

    __slots__ = ("rfd", "wfd", "sock", "parser", "out", "queued", "sent")

    def __init__(self, rfd: int, wfd: int, sock: socket.socket | None = None):
        self.rfd, self.wfd, self.sock = rfd, wfd, sock
        self.parser = pr.CommandParser()
        self.out: collections.deque[bytes] = collections.deque()
        self.queued = 0  # bytes in out, minus the sent part of the first
        self.sent = 0


class TableEmulator:
    """The rotary table device.  ``url`` is what :class:`RotaryTableClient` opens.

    >>> with TableEmulator() as emu:            # pty; emu.url == '/dev/pts/N'
    ...     with RotaryTableClient(emu.url) as table: table.move_to(1.0)

    TCP mode (``tcp_port``) serves **one controller at a time**, like the serial
    line it stands for: while a host is connected the emulator stops listening, so a
    second host's connect is refused (``ConnectionRefusedError`` at open); the port
    listens again when the first host disconnects.

    Counters: ``commands`` (lines answered), ``dropped_replies`` (whole replies
    dropped by the output cap), ``connections`` (TCP controllers served).  With
    ``record=True``, ``transcript`` lists ``(Command or Answer received, reply bytes)``
    for every answered line (for tests that need the device's true answers).
    """

    def __init__(self, params: TableParams | None = None, *, tcp_port: int | None = None,
                 host: str = "127.0.0.1", trigger_hz: float | None = None,
                 substeps: int = 2, poll_s: float = 0.002, out_cap: int = OUT_CAP, record: bool = False):
        if tcp_port is not None and not (isinstance(tcp_port, int) and 0 <= tcp_port <= 65535):
            raise ValueError(f"TCP port must be an integer in 0..65535, got {tcp_port!r}")
        if trigger_hz is not None and not (0.0 < trigger_hz < float("inf")):
            raise ValueError(f"trigger_hz must be a finite number > 0, got {trigger_hz!r}")
        self.sim = TableSim(params, substeps=substeps)
        self.lock = threading.RLock()  # guards sim; hold it to read state consistently
        self.poll_s = poll_s
        self.out_cap = int(out_cap)
        self.trigger_period = 1.0 / trigger_hz if trigger_hz else None
        self._next_trigger = self.trigger_period
        self._links: list[_Link] = []
        self._listener: socket.socket | None = None
        self._pty_slave: int | None = None
        self._sel = selectors.DefaultSelector()  # epoll/kqueue: any fd number (select() stops at 1024)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0: float | None = None
        self._serving = False
        self.commands = 0  # commands and malformed lines answered
        self.dropped_replies = 0
        self.connections = 0
        self.transcript: list | None = [] if record else None
        self.host = host
        if tcp_port is None:
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no \r -> \n mapping before a client opens it
            os.set_blocking(master, False)
            self._pty_slave = slave
            self.path = os.ttyname(slave)
            self.url = self.path
            self._links.append(_Link(master, master))
            self.port = None
        else:
            self.port = tcp_port
            self._listen()
            self.port = self._listener.getsockname()[1]
            self.path = None
            self.url = f"socket://{host}:{self.port}"

    def _listen(self) -> None:
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((self.host, self.port))
            ls.listen(1)
        except OSError:
            ls.close()
            raise
        ls.setblocking(False)
        self._listener = ls

    def _unlisten(self) -> None:
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    # ------------------------------------------------------------- timing

    def sim_time_now(self) -> float:
        """Simulated time that corresponds to the wall clock now."""
        if self._t0 is None:
            self._t0 = time.monotonic()
        return time.monotonic() - self._t0

    def _advance(self, t: float) -> None:
        sim = self.sim
        if t - sim.time > _MAX_LAG:
            # Stalled (debugger, overloaded machine): skip the gap rather than run a
            # burst that would delay replies further.
            self._t0 += t - sim.time - self.poll_s
            t = sim.time + self.poll_s
        period = self.trigger_period
        if period is not None:
            while self._next_trigger <= t:
                sim.advance_to(self._next_trigger)
                sim.trigger(self._next_trigger)
                self._next_trigger += period
        sim.advance_to(t)

    def advance(self) -> float:
        """Bring the simulation to now; returns the sim time (call with the lock)."""
        t = self.sim_time_now()
        self._advance(t)
        return t

    # --------------------------------------------------------- in-process API

    def trigger(self) -> float:
        """The probe's sync pulse, now: latch the encoder; returns the sim time."""
        with self.lock:
            t = self.advance()
            self.sim.trigger(t)
            return t

    def position(self) -> float:
        """Encoder position now (rad), as H would report it."""
        with self.lock:
            t = self.advance()
            return self.sim.controller.position(self.sim.state, self.sim.counts_at(t))

    # ------------------------------------------------------------ the loop

    def _handle(self, link: _Link, data: bytes) -> None:
        items = link.parser.feed(data)
        if not items:
            return
        with self.lock:
            t = self.advance()
            for item in items:
                if isinstance(item, pr.Answer):
                    line = pr.format_answer(item)
                else:
                    line = pr.format_reply(self.sim.command(item, t), item.op, item.tag)
                if self.transcript is not None:
                    self.transcript.append((item, line))
                self._queue(link, line)
            self.commands += len(items)
        self._flush(link)

    def _queue(self, link: _Link, line: bytes) -> None:
        link.out.append(line)
        link.queued += len(line)
        out = link.out
        while link.queued > self.out_cap and len(out) > 1:
            # Drop the oldest reply not yet started (never the one partly written).
            i = 1 if link.sent else 0
            old = out[i]
            del out[i]
            link.queued -= len(old)
            self.dropped_replies += 1

    def _flush(self, link: _Link) -> None:
        out = link.out
        try:
            while out:
                first = out[0]
                n = os.write(link.wfd, first[link.sent:] if link.sent else first)
                link.queued -= n
                if link.sent + n < len(first):
                    link.sent += n
                    break
                out.popleft()
                link.sent = 0
        except BlockingIOError:
            pass
        except OSError:
            out.clear()  # peer gone: the bytes go nowhere, as on a real line
            link.queued = link.sent = 0

    def _drop(self, link: _Link) -> None:
        self._links.remove(link)
        self._unregister(link.rfd)
        if link.sock is not None:
            link.sock.close()
        if self.port is not None and not self._stop.is_set() and not any(k.sock for k in self._links):
            try:
                self._listen()  # the controller left: accept the next one
            except OSError:
                self._listener = None  # port taken meanwhile: nobody else can connect

    def _unregister(self, fd: int) -> None:
        try:
            self._sel.unregister(fd)
        except (KeyError, ValueError, OSError):
            pass

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._links.append(_Link(sock.fileno(), sock.fileno(), sock))
        self.connections += 1
        # One controller at a time: stop listening until it disconnects, so a second
        # host is refused at connect (a pending one in the backlog is reset).
        self._unregister(self._listener.fileno())
        self._unlisten()

    def _sync_selector(self) -> None:
        """(Re)register every fd with the events it needs now."""
        sel = self._sel
        want: dict[int, int] = {self._wake_r: selectors.EVENT_READ}
        if self._listener is not None:
            want[self._listener.fileno()] = selectors.EVENT_READ
        for link in self._links:
            want[link.rfd] = selectors.EVENT_READ | (selectors.EVENT_WRITE if link.out else 0)
        for key in list(sel.get_map().values()):
            if key.fd not in want:
                self._unregister(key.fd)
        for fd, events in want.items():
            try:
                key = sel.get_key(fd)
            except KeyError:
                sel.register(fd, events)
                continue
            if key.events != events:
                sel.modify(fd, events)

    def serve_forever(self) -> None:
        """Run until :meth:`stop` (from another thread or a signal handler)."""
        with self.lock:
            self.sim_time_now()  # anchor sim time 0 to now
        self._serving = True
        try:
            while not self._stop.is_set():
                self._sync_selector()
                try:
                    ready = self._sel.select(self.poll_s)
                except (OSError, ValueError):
                    ready = []
                fds = {key.fd: mask for key, mask in ready}
                if self._wake_r in fds:
                    try:
                        os.read(self._wake_r, 64)
                    except OSError:
                        pass
                if self._listener is not None and self._listener.fileno() in fds:
                    self._accept()
                for link in list(self._links):
                    mask = fds.get(link.rfd, 0)
                    if mask & selectors.EVENT_READ:
                        try:
                            data = os.read(link.rfd, 4096)
                        except BlockingIOError:
                            continue
                        except OSError:
                            data = b""
                        if not data:
                            if link.sock is not None:
                                self._drop(link)  # TCP peer closed
                            continue
                        self._handle(link, data)
                    elif mask & selectors.EVENT_WRITE:
                        self._flush(link)
                with self.lock:
                    self.advance()
        finally:
            self._close_fds()
            self._serving = False

    def start(self) -> "TableEmulator":
        """Serve in a daemon thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="table-emulator", daemon=True)
        self._serving = True  # before the thread runs, so an early stop() joins it
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the port (a client sees the device vanish)."""
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        if self._serving:
            # From another thread: wait for the loop to close the fds.  From a signal
            # handler inside serve_forever: the loop closes them when it returns.
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(timeout=5.0)
                self._thread = None
        else:
            self._close_fds()

    def _close_fds(self) -> None:
        if self._wake_r < 0:
            return
        self._sel.close()
        for link in list(self._links):
            if link.sock is not None:
                link.sock.close()
            else:
                _close(link.rfd)
        self._links.clear()
        self._unlisten()
        if self._pty_slave is not None:
            _close(self._pty_slave)
            self._pty_slave = None
        _close(self._wake_r)
        _close(self._wake_w)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> "TableEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _close(fd: int) -> None:
    if fd is not None and fd >= 0:
        try:
            os.close(fd)
        except OSError:
            pass


def run_emulator(emu: TableEmulator, out=sys.stdout) -> int:
    """Serve in this thread until SIGINT/SIGTERM; print where to connect first."""
    import signal

    def _on_signal(signum, frame):
        emu.stop()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(emu.url, file=out, flush=True)
        emu.serve_forever()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
