"""Host side of the table protocol: :class:`RotaryTableClient` over any pyserial URL.

SI in the API (rad, rad/s, rad/s^2), degrees on the wire (protocol.py converts).
Each call is one transaction under a lock (docs/protocol.md "Host rules"): drop
stale input, send the command with a fresh tag (cycling 0..255), read lines until
the reply whose letter is the command's and whose tag is the one just sent.  Every
other line (noise, a late or duplicated reply to an earlier command, a fragment) is
discarded and counted, so a call returns the device's answer to *this* command or
raises a named error — never another command's answer.  Commands that are safe to
repeat (all but R) are retried (``retries``) after a timeout or a syntax-class error
reply, with a new tag, since the client only sends well-formed lines and such an
error can only come from a line corrupted on the way.

The port is opened exclusively (pyserial ``exclusive=True``: ``flock`` on POSIX,
native on Windows) and, for a local device path, guarded by a lock file that records
the holder; a second client fails at open with :class:`TablePortBusyError` naming
the process that holds the port.
"""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
import threading
import time

import serial

from scancell.units import rad_to_deg

from . import protocol as pr

try:  # POSIX; on other platforms the OS's exclusive open is the guard
    import fcntl
    import termios
    _PORT_ERRORS: tuple = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - Windows
    fcntl = None
    _PORT_ERRORS = (serial.SerialException, OSError)


class TableError(Exception):
    """Base of every error the table client raises."""


class TableTimeoutError(TableError, TimeoutError):
    """No matching reply within the timeout (silent or babbling device, broken line)."""


class TableDisconnectedError(TableTimeoutError):
    """The port itself failed (device unplugged, emulator stopped) or cannot be opened."""


class TablePortBusyError(TableError):
    """Another process holds the table's port: opening it would steal its replies."""


class TableReplyError(TableError):
    """The device answered ``<op>E<code>``: the command was not executed."""

    def __init__(self, command: pr.Command, code: pr.ErrorCode, line: bytes | None = None):
        self.command, self.code = command, code
        text = (line or pr.format_command(command)).decode("ascii", "replace").strip()
        super().__init__(f"table rejected {text}: E{int(code)} ({code.name.lower()})")


# Error codes a well-formed line cannot earn: corruption on the way, worth a retry.
_LINE_ERRORS = frozenset({pr.ErrorCode.UNKNOWN_COMMAND, pr.ErrorCode.BAD_NUMBER,
                          pr.ErrorCode.LINE_TOO_LONG, pr.ErrorCode.BAD_TERMINATOR})
_SHOWN_LINES = 3  # discarded lines quoted in a timeout message
_MAX_PENDING = 4096  # bytes without a terminator kept; beyond, only the tail
_URL_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")


# ------------------------------------------------------------------ port lock


def lock_dir() -> str:
    """Where the port lock files live (``$SCANCELL_LOCK_DIR`` or the temp dir)."""
    return os.environ.get("SCANCELL_LOCK_DIR") or os.path.join(tempfile.gettempdir(), "scancell-locks")


def _lock_path(device: str) -> str:
    real = os.path.realpath(device)
    return os.path.join(lock_dir(), "LCK.." + real.strip("/").replace("/", "_") + ".lock")


def _describe_pid(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().replace(b"\0", b" ").decode("utf-8", "replace").strip()
    except OSError:
        cmd = ""
    return f"pid {pid}" + (f" ({cmd[:120]})" if cmd else "")


def port_holders(device: str) -> list[str]:
    """Processes that have ``device`` open (Linux ``/proc``; [] where unknown)."""
    real = os.path.realpath(device)
    found = []
    try:
        pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return []
    for pid in pids:
        if pid == os.getpid():
            continue
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}") == real:
                    found.append(_describe_pid(pid))
                    break
            except OSError:
                continue
    return found


class PortLock:
    """An advisory lock file for a local device path, holding who has the port.

    ``flock`` on the file (released by the OS when the holder dies, so a crash
    leaves no stale lock); the file's text names the holder for the next one."""

    def __init__(self, device: str):
        self.device = device
        self.path = _lock_path(device)
        self._fd: int | None = None

    def acquire(self) -> "PortLock":
        if fcntl is None:  # pragma: no cover - Windows opens ports exclusively
            return self
        os.makedirs(os.path.dirname(self.path), exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                holder = os.read(fd, 512).decode("utf-8", "replace").strip()
            finally:
                os.close(fd)
            raise TablePortBusyError(
                f"table port {self.device} is in use by {holder or 'another process'} "
                f"(lock {self.path}); one client per port: stop it first") from None
        os.ftruncate(fd, 0)
        cmd = " ".join(sys.argv)[:120]
        os.write(fd, f"pid {os.getpid()} ({cmd}) since {time.strftime('%H:%M:%S')}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def open_port(url: str, *, baudrate: int = pr.DEFAULT_BAUDRATE, timeout: float = 0.5,
              exclusive: bool = True) -> tuple[serial.SerialBase, PortLock | None]:
    """Open ``url`` for the client: (port, lock or None); raises TablePortBusyError
    when another process holds it, TableDisconnectedError when it cannot be opened."""
    local = not _URL_SCHEME.match(url)
    lock = PortLock(url).acquire() if exclusive and local else None
    try:
        # A short read timeout: the call's deadline is enforced by the client's loop,
        # so the port is never reconfigured per call.
        port = serial.serial_for_url(url, baudrate=baudrate, timeout=min(0.05, timeout),
                                     write_timeout=timeout, exclusive=(True if exclusive and local else None))
    except (serial.SerialException, OSError, ValueError) as err:
        if lock is not None:
            lock.release()
        text = str(err)
        if exclusive and local and ("exclusively lock" in text or "Resource temporarily unavailable" in text):
            who = port_holders(url)
            raise TablePortBusyError(f"table port {url} is held exclusively by "
                                     f"{', '.join(who) if who else 'another process'}: {err}") from None
        hint = ""
        if isinstance(err, ConnectionRefusedError) or "refused" in text.lower():
            hint = " (nothing listens there, or the emulator is serving another controller: one at a time)"
        raise TableDisconnectedError(f"cannot open table at {url}: {err}{hint}") from err
    return port, lock


# -------------------------------------------------------------------- client


class RotaryTableClient:
    """The rotary table at ``url``: a device path, a pty path, ``socket://host:port``,
    ``rfc2217://host:port`` (anything ``serial.serial_for_url`` opens).

    ``baudrate`` (default 115200, 8N1) is the line's; ``timeout`` bounds each attempt
    (s); ``retries`` repeats idempotent commands; ``exclusive`` (default True) locks
    the port (see the module doc).  Thread-safe; a context manager.

    Counters: ``discarded`` (lines that were not the awaited reply), ``timeouts``,
    ``retried``.
    """

    def __init__(self, url: str, *, baudrate: int = pr.DEFAULT_BAUDRATE, timeout: float = 0.5,
                 retries: int = 1, exclusive: bool = True):
        if not (isinstance(baudrate, int) and baudrate > 0):
            raise ValueError(f"baudrate must be a positive integer, got {baudrate!r}")
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout must be a finite number of seconds > 0, got {timeout!r}")
        if not (isinstance(retries, int) and retries >= 0):
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        self.url = url
        self.baudrate = baudrate
        self.timeout = float(timeout)
        self.retries = retries
        self._lock = threading.RLock()
        self._buf = bytearray()
        self._tag = -1
        self._unanswered: dict[int, float] = {}  # tag -> when its command timed out
        self._quarantine_s = max(1.0, 10.0 * self.timeout)
        self._residual_mdeg = 0.0  # what move_by/move_to could not send (below 0.001 deg)
        self.discarded = self.timeouts = self.retried = 0
        self._ser, self._port_lock = open_port(url, baudrate=baudrate, timeout=self.timeout, exclusive=exclusive)

    # ---------------------------------------------------------------- API

    def position(self) -> float:
        """Instantaneous table angle from the encoder (rad, multi-turn)."""
        return self._request(pr.Command(pr.READ_POSITION)).angle

    def latched_position(self) -> float:
        """Table angle latched by the last probe sync trigger (rad)."""
        return self._request(pr.Command(pr.READ_LATCHED)).angle

    read_position = position
    read_latched = latched_position

    def move_to(self, angle: float) -> None:
        """Absolute move to ``angle`` (rad, multi-turn: 4*pi is two turns from 0),
        sent to the millidegree; the rounding is kept for the next :meth:`move_by`."""
        want = rad_to_deg(float(angle)) * pr.MDEG_PER_DEG
        with self._lock:
            self._request(pr.Command(pr.MOVE_TO, float(angle)))
            self._residual_mdeg = want - round(want)

    def move_by(self, delta: float) -> None:
        """Relative move by ``delta`` (rad), from the last commanded target.

        The wire carries 0.001 deg; what a step cannot carry is kept and added to the
        next one, so repeated moves add up exactly (10 x 0.15 deg = 1.5 deg, 1000 x
        0.0004 deg = 0.4 deg).  A rejected or timed-out move leaves the remainder as
        it was."""
        if not math.isfinite(delta):
            raise ValueError(f"command R needs a finite value, got {delta!r}")
        with self._lock:
            want = rad_to_deg(float(delta)) * pr.MDEG_PER_DEG + self._residual_mdeg
            send = round(want)
            self._request(pr.Command(pr.MOVE_BY, pr.from_mdeg(send)))
            self._residual_mdeg = want - send

    def set_speed(self, speed: float) -> None:
        """Top speed of the next P/R (rad/s)."""
        self._request(pr.Command(pr.SET_SPEED, float(speed)))

    def set_acceleration(self, accel: float) -> None:
        """Acceleration of the next P/R (rad/s^2)."""
        self._request(pr.Command(pr.SET_ACCEL, float(accel)))

    def send(self, cmd: pr.Command) -> pr.Reply:
        """Any command as a message (its tag is the client's); returns its reply
        (error replies raise)."""
        return self._request(cmd)

    def close(self) -> None:
        with self._lock:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
            if self._port_lock is not None:
                self._port_lock.release()
                self._port_lock = None

    def __enter__(self) -> "RotaryTableClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------- transport

    def _next_tag(self) -> int:
        """The next tag in 0..255, skipping tags whose command timed out recently: its
        reply may still come, and must not pass for a later command's (tags repeat
        every 256 commands, a few tenths of a second at full speed)."""
        now = time.monotonic()
        quiet = self._unanswered
        for _ in range(pr.MAX_TAG + 1):
            self._tag = (self._tag + 1) % (pr.MAX_TAG + 1)
            t = quiet.get(self._tag)
            if t is None or now - t > self._quarantine_s:
                quiet.pop(self._tag, None)
                return self._tag
        return self._tag  # every tag timed out within the quarantine: the line is dead anyway

    def _request(self, cmd: pr.Command) -> pr.Reply:
        pr.format_command(cmd, 0)  # ValueError on NaN/inf/overlong before anything is sent
        attempts = 1 + (self.retries if cmd.op != pr.MOVE_BY else 0)
        t_start = time.monotonic()
        with self._lock:
            for attempt in range(1, attempts + 1):
                last = attempt == attempts
                tag = self._next_tag()
                line = pr.format_command(cmd, tag)
                try:
                    reply = self._transact(cmd.op, line, tag, attempt, attempts, t_start)
                except TableDisconnectedError:
                    raise
                except TableTimeoutError:
                    self.timeouts += 1
                    self._unanswered[tag] = time.monotonic()
                    if last:
                        raise
                    self.retried += 1
                    self._resync()
                    continue
                if isinstance(reply, pr.ErrorReply):
                    if reply.code in _LINE_ERRORS and not last:
                        self.retried += 1
                        continue
                    raise TableReplyError(cmd, reply.code, line)
                return reply
        raise AssertionError("unreachable")

    def _transact(self, op: str, line: bytes, tag: int, attempt: int, attempts: int, t_start: float) -> pr.Reply:
        ser = self._ser
        t0 = time.monotonic()
        try:
            self._drain()
            ser.write(line)
        except serial.SerialTimeoutException as err:
            raise TableTimeoutError(f"table at {self.url}: writing {line!r} timed out after "
                                    f"{time.monotonic() - t0:.3f} s") from err
        except _PORT_ERRORS as err:
            raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err
        deadline = t0 + self.timeout
        seen_lines: list[bytes] = []
        n_lines = n_bytes = 0
        while True:
            raw, n_new = self._readline(deadline)
            n_bytes += n_new
            if raw is None:
                break
            answer = pr.parse_reply(raw)
            if answer is not None and answer.op == op and answer.tag == tag:
                return answer.reply
            n_lines += 1
            self.discarded += 1
            if len(seen_lines) < _SHOWN_LINES:
                seen_lines.append(raw[:40])
        elapsed = time.monotonic() - t0
        pending = len(self._buf)
        if n_bytes == 0:
            what = ("nothing received: a silent device (powered, connected, the right port, "
                    f"{self.baudrate} baud?)")
        else:
            shown = ", ".join(repr(x) for x in seen_lines)
            what = (f"received {n_bytes} bytes, {n_lines} lines that were not its reply"
                    + (f" ({shown}{', ...' if n_lines > len(seen_lines) else ''})" if seen_lines else "")
                    + (f" and {pending} bytes without a terminator" if pending else "")
                    + ": a babbling or mismatched device (baud rate, protocol version 2?)")
        tries = f"; attempt {attempt} of {attempts}, {time.monotonic() - t_start:.3f} s in all" if attempts > 1 else ""
        raise TableTimeoutError(f"table at {self.url}: no reply to {line!r} after {elapsed:.3f} s "
                                f"(timeout {self.timeout:g} s{tries}): {what}")

    def _drain(self) -> None:
        """Drop everything received before this command (stale, not its reply)."""
        ser, buf = self._ser, self._buf
        if buf:
            self.discarded += buf.count(pr.CR)
            buf.clear()
        ser.reset_input_buffer()

    def _readline(self, deadline: float) -> tuple[bytes | None, int]:
        """(next CR-terminated line or None at the deadline, bytes read meanwhile)."""
        ser, buf = self._ser, self._buf
        got = 0
        while True:
            i = buf.find(pr.CR)
            if i >= 0:
                raw = bytes(buf[:i])
                del buf[: i + 1]
                return raw, got
            if time.monotonic() >= deadline:
                return None, got
            try:
                chunk = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError) as err:
                raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err
            if chunk:
                got += len(chunk)
                buf += chunk
                if len(buf) > _MAX_PENDING and buf.find(pr.CR) < 0:
                    del buf[:-64]  # a babbling line: keep only the tail

    def _resync(self) -> None:
        """After a timeout: end any partial line at the device (a bare ``\\r``; it
        ignores empty lines, answers an error to a fragment); that answer, like any
        other stale line, is dropped before the next command."""
        try:
            self._ser.write(pr.CR)
        except (serial.SerialException, OSError) as err:
            raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err


def open_table(url: str, timeout: float, client_factory=None, what: str = "table url",
               baudrate: int = pr.DEFAULT_BAUDRATE) -> "RotaryTableClient":
    """The client for ``url``, checked with one ``H``: ValueError naming the url if the
    device is missing, held by another process, or silent (nothing moves).
    ``client_factory(url, timeout)`` makes the client (default RotaryTableClient)."""
    try:
        client = (client_factory(url, timeout) if client_factory is not None
                  else RotaryTableClient(url, timeout=timeout, baudrate=baudrate))
    except (TableError, OSError) as err:
        raise ValueError(f"{what} {url!r}: cannot open the table: {err}") from None
    try:
        client.position()
    except TableError as err:
        client.close()
        raise ValueError(f"{what} {url!r}: the device does not answer H "
                         f"(is it the table, or is the emulator running?): {err}") from None
    return client
