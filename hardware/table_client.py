"""Host side of the table protocol: :class:`RotaryTableClient` over any pyserial URL.

SI in the API (rad, rad/s, rad/s^2), degrees on the wire (protocol.py converts).
Each call is one transaction under a lock: flush stale input, send, read lines until
the expected reply kind arrives or the deadline passes.  Lines that are not that
reply (noise, a late reply to an earlier timed-out command) are skipped, which
resynchronises the stream.  Commands that are safe to repeat (all but R) are retried
once after a timeout or a syntax-class error reply, since the client only sends
well-formed lines and such an error can only come from a corrupted line.
"""

from __future__ import annotations

import threading
import time

import serial

from . import protocol as pr


class TableError(Exception):
    """Base of every error the table client raises."""


class TableTimeoutError(TableError, TimeoutError):
    """No valid reply within the timeout (silent device, broken line)."""


class TableDisconnectedError(TableTimeoutError):
    """The port itself failed (device unplugged, emulator stopped)."""


class TableReplyError(TableError):
    """The device answered ``E<code>``: the command was not executed."""

    def __init__(self, command: pr.Command, code: pr.ErrorCode):
        self.command, self.code = command, code
        line = pr.format_command(command).decode("ascii", "replace").strip()
        super().__init__(f"table rejected {line}: E{int(code)} ({code.name.lower()})")


# Error codes a well-formed line cannot earn: corruption on the way, worth a retry.
_LINE_ERRORS = frozenset({pr.ErrorCode.UNKNOWN_COMMAND, pr.ErrorCode.BAD_NUMBER,
                          pr.ErrorCode.LINE_TOO_LONG, pr.ErrorCode.BAD_TERMINATOR})


class RotaryTableClient:
    """The rotary table at ``url``: a device path, a pty path, ``socket://host:port``,
    ``rfc2217://host:port`` (anything ``serial.serial_for_url`` opens).

    ``timeout`` bounds every call (s); ``retries`` repeats idempotent commands.
    Thread-safe; a context manager.
    """

    def __init__(self, url: str, *, baudrate: int = 9600, timeout: float = 0.5, retries: int = 1):
        self.url = url
        self.timeout = float(timeout)
        self.retries = int(retries)
        self._lock = threading.Lock()
        self._buf = bytearray()
        try:
            # A short read timeout: the call's deadline is enforced by our loop, so
            # the port is never reconfigured per call.
            self._ser = serial.serial_for_url(url, baudrate=baudrate, timeout=min(0.05, self.timeout),
                                              write_timeout=self.timeout)
        except (serial.SerialException, OSError, ValueError) as err:
            raise TableDisconnectedError(f"cannot open table at {url}: {err}") from err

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
        """Absolute move to ``angle`` (rad, multi-turn: 4*pi is two turns from 0)."""
        self._request(pr.Command(pr.MOVE_TO, float(angle)))

    def move_by(self, delta: float) -> None:
        """Relative move by ``delta`` (rad), from the last commanded target."""
        self._request(pr.Command(pr.MOVE_BY, float(delta)))

    def set_speed(self, speed: float) -> None:
        """Top speed of the next P/R (rad/s)."""
        self._request(pr.Command(pr.SET_SPEED, float(speed)))

    def set_acceleration(self, accel: float) -> None:
        """Acceleration of the next P/R (rad/s^2)."""
        self._request(pr.Command(pr.SET_ACCEL, float(accel)))

    def send(self, cmd: pr.Command) -> pr.Reply:
        """Any command as a message; returns its reply (errors raise)."""
        return self._request(cmd)

    def close(self) -> None:
        with self._lock:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> "RotaryTableClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------- transport

    def _request(self, cmd: pr.Command) -> pr.Reply:
        line = pr.format_command(cmd)  # ValueError on NaN/inf before anything is sent
        want_position = cmd.op in (pr.READ_POSITION, pr.READ_LATCHED)
        attempts = 1 + (self.retries if cmd.op != pr.MOVE_BY else 0)
        with self._lock:
            for attempt in range(attempts):
                last = attempt == attempts - 1
                try:
                    reply = self._transact(line, want_position)
                except TableDisconnectedError:
                    raise
                except TableTimeoutError:
                    if last:
                        raise
                    self._resync()
                    continue
                if isinstance(reply, pr.ErrorReply):
                    if reply.code in _LINE_ERRORS and not last and cmd.op != pr.MOVE_BY:
                        continue
                    raise TableReplyError(cmd, reply.code)
                return reply
        raise AssertionError("unreachable")

    def _transact(self, line: bytes, want_position: bool) -> pr.Reply:
        ser = self._ser
        try:
            if self._buf or ser.in_waiting:
                self._buf.clear()
                ser.reset_input_buffer()  # stale bytes: not the reply to this command
            ser.write(line)
        except serial.SerialTimeoutException as err:
            raise TableTimeoutError(f"table at {self.url}: write timed out") from err
        except (serial.SerialException, OSError) as err:
            raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err
        deadline = time.monotonic() + self.timeout
        while True:
            raw = self._readline(deadline)
            if raw is None:
                raise TableTimeoutError(
                    f"table at {self.url}: no reply to {line!r} within {self.timeout:g} s")
            reply = pr.parse_reply(raw)
            if reply is None:
                continue  # noise on the line
            if isinstance(reply, pr.ErrorReply):
                return reply
            if want_position == isinstance(reply, pr.PositionReply):
                return reply
            # A reply of the other kind: late answer to an earlier command; skip it.

    def _readline(self, deadline: float) -> bytes | None:
        ser, buf = self._ser, self._buf
        while True:
            i = buf.find(pr.CR)
            if i >= 0:
                raw = bytes(buf[:i])
                del buf[: i + 1]
                return raw
            if time.monotonic() >= deadline:
                return None
            try:
                chunk = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError) as err:
                raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err
            if chunk:
                buf += chunk
                if len(buf) > 4096:
                    del buf[:-64]  # a babbling line: keep only the tail

    def _resync(self) -> None:
        """After a timeout: end any partial line at the device (a bare ``\\r``; it
        ignores empty lines, answers an error to a fragment), let its answer arrive,
        drop everything."""
        try:
            self._ser.write(pr.CR)
            time.sleep(0.01)
            self._buf.clear()
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError) as err:
            raise TableDisconnectedError(f"table at {self.url} vanished: {err}") from err
