"""The table as a device: :class:`TableSim` in real time behind a pty or TCP port.

One thread runs a select loop: it keeps the simulation at wall-clock time (waking at
least every ``poll_s``), feeds received bytes to the protocol parser, executes each
command at the instant it arrived and writes the reply at once.  The sync trigger
comes from outside the protocol, as on the hardware: ``trigger_hz`` (a periodic
probe) and :meth:`TableEmulator.trigger` (in-process).
"""

from __future__ import annotations

import os
import select
import socket
import sys
import threading
import time
import tty

from . import protocol as pr
from .firmware import TableSim
from .table_params import TableParams

_OUT_CAP = 1 << 16  # bytes queued for a reader that does not read; older ones drop
_MAX_LAG = 0.25  # s; a sim further behind the wall clock skips time (process stalled)


class _Link:
    """One byte stream to a host: a parser and an output queue."""

    __slots__ = ("rfd", "wfd", "sock", "parser", "out")

    def __init__(self, rfd: int, wfd: int, sock: socket.socket | None = None):
        self.rfd, self.wfd, self.sock = rfd, wfd, sock
        self.parser = pr.CommandParser()
        self.out = bytearray()


class TableEmulator:
    """The rotary table device.  ``url`` is what :class:`RotaryTableClient` opens.

    >>> with TableEmulator() as emu:            # pty; emu.url == '/dev/pts/N'
    ...     with RotaryTableClient(emu.url) as table: table.move_to(1.0)
    """

    def __init__(self, params: TableParams | None = None, *, tcp_port: int | None = None,
                 host: str = "127.0.0.1", trigger_hz: float | None = None,
                 substeps: int = 2, poll_s: float = 0.002):
        self.sim = TableSim(params, substeps=substeps)
        self.lock = threading.RLock()  # guards sim; hold it to read state consistently
        self.poll_s = poll_s
        self.trigger_period = 1.0 / trigger_hz if trigger_hz else None
        self._next_trigger = self.trigger_period
        self._links: list[_Link] = []
        self._listener: socket.socket | None = None
        self._pty_slave: int | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0: float | None = None
        self._serving = False
        self.commands = 0  # commands and malformed lines answered
        if tcp_port is None:
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no \r -> \n mapping before a client opens it
            os.set_blocking(master, False)
            self._pty_slave = slave
            self.path = os.ttyname(slave)
            self.url = self.path
            self._links.append(_Link(master, master))
        else:
            ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            ls.bind((host, tcp_port))
            ls.listen(4)
            ls.setblocking(False)
            self._listener = ls
            self.port = ls.getsockname()[1]
            self.path = None
            self.url = f"socket://{host}:{self.port}"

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
                reply = item if isinstance(item, pr.ErrorReply) else self.sim.command(item, t)
                link.out += pr.format_reply(reply)
            self.commands += len(items)
        self._flush(link)

    def _flush(self, link: _Link) -> None:
        if not link.out:
            return
        try:
            n = os.write(link.wfd, link.out)
            del link.out[:n]
        except BlockingIOError:
            pass
        except OSError:
            link.out.clear()  # peer gone: the bytes go nowhere, as on a real line
        if len(link.out) > _OUT_CAP:
            del link.out[: len(link.out) - _OUT_CAP]

    def _drop(self, link: _Link) -> None:
        self._links.remove(link)
        if link.sock is not None:
            link.sock.close()

    def serve_forever(self) -> None:
        """Run until :meth:`stop` (from another thread or a signal handler)."""
        with self.lock:
            self.sim_time_now()  # anchor sim time 0 to now
        self._serving = True
        try:
            while not self._stop.is_set():
                rl = [self._wake_r] + [k.rfd for k in self._links]
                if self._listener is not None:
                    rl.append(self._listener.fileno())
                wl = [k.wfd for k in self._links if k.out]
                try:
                    r, w, _ = select.select(rl, wl, [], self.poll_s)
                except (OSError, ValueError):
                    r, w = [], []
                if self._wake_r in r:
                    try:
                        os.read(self._wake_r, 64)
                    except OSError:
                        pass
                if self._listener is not None and self._listener.fileno() in r:
                    try:
                        sock, _ = self._listener.accept()
                        sock.setblocking(False)
                        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        self._links.append(_Link(sock.fileno(), sock.fileno(), sock))
                    except OSError:
                        pass
                for link in list(self._links):
                    if link.rfd in r:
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
                    elif link.wfd in w:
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
        for link in list(self._links):
            if link.sock is not None:
                link.sock.close()
            else:
                _close(link.rfd)
        self._links.clear()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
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
