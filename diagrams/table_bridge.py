"""``scancell table-bridge``: the process that owns the table's serial port and
speaks LCM — the usual driver-process pattern (one process per device; the diagram
only sees messages).

Loop, at ``status_hz``: handle LCM until the next status instant (each command
message is handled as it arrives: a new session resets the batch memory; a new seq
is executed at once, its commands in order; a new trigger count reads ``L``), then
read ``H``, estimate the speed (``hardware.readings.motion_from_readings``, the
same estimator as ``!SerialTable``) and publish ``table_status_t``.

Security: the bridge executes a command message only if it is signed (HMAC-SHA256,
``table_command_t.auth``) with this run's key, a random secret the bridge writes at
start to a file only its user can read (``lcm_table.token_file``; the diagram reads
it when it builds), and is not older than the last command it accepted.  Anything
else on the command channel (another process, another host's datagram, a message
recorded earlier and replayed) is counted (``refused``) and ignored.  The key itself
never travels: any local process can join the multicast group and read the
commands, but cannot sign one.  See docs/drivers.md "Keeping the table's
LCM traffic on this machine" for what confines the traffic itself.

Errors: a missing or silent device at start → ValueError naming the url (exit 1
before any LCM traffic).  A rejected command or a timeout → printed, and reported in
every status of that session (``error``; the diagram stops its run with it); the
bridge keeps serving, and a new session clears it.  A vanished device (the port
itself fails) → a last status with the error, then the bridge exits with it.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from pydrake.lcm import DrakeLcm

from scancell.diagrams.lcm_table import channels, make_status, message_to_batch, verify, write_key
from scancell.diagrams.lcmtypes import table_command_t
from scancell.diagrams.scenario import DEFAULT_TABLE_LCM_URL
from scancell.hardware.readings import motion_from_readings, trim_window
from scancell.hardware.protocol import DEFAULT_BAUDRATE
from scancell.hardware.table_client import TableDisconnectedError, TableError, open_table
from scancell.units import rad_to_deg


class TableBridge:
    """The serial table at ``url`` on LCM ``lcm_url`` (see the module docstring)."""

    def __init__(self, url: str, lcm_url: str = DEFAULT_TABLE_LCM_URL,
                 channel_prefix: str = "SCANCELL_TABLE", status_hz: float = 50.0, timeout: float = 0.5,
                 client_factory=None, out=sys.stdout, baudrate: int = DEFAULT_BAUDRATE):
        if not status_hz > 0:
            raise ValueError(f"--status-hz must be > 0, got {status_hz!r}")
        self.url, self.lcm_url, self.out = url, lcm_url, out
        self.period = 1.0 / float(status_hz)
        self.command_channel, self.status_channel = channels(channel_prefix)
        self.client = open_table(url, timeout, client_factory, what="table-bridge --url",
                                 baudrate=baudrate)  # ValueError: missing, busy or silent
        try:
            self.lcm = DrakeLcm(lcm_url)
        except RuntimeError as err:
            self.client.close()
            raise ValueError(f"table-bridge --lcm-url {lcm_url!r}: {err}") from None
        # This run's key: only a diagram that read it from the key file (this user) can
        # sign commands; other datagrams on the channel are counted and refused.
        self.key, self.token_path = write_key(channel_prefix)
        self.refused = 0
        self.last_stamp = 0  # timestamp of the newest command accepted (older ones: replays)
        self.lcm.Subscribe(self.command_channel, self._on_command)
        self.session = 0
        self.last_seq = 0
        self.trigger_count = 0
        self.latched = self.client.latched_position()
        self.position = self.client.position()
        self.readings: tuple = ((time.monotonic(), self.position),)
        self.velocity, self.moving = 0.0, False
        self.error = ""
        self.fatal: TableDisconnectedError | None = None
        self.batches = self.commands = self.statuses = self.sessions = 0
        self._stop = threading.Event()

    def log(self, text: str) -> None:
        print(f"table-bridge: {text}", file=self.out, flush=True)

    # -- LCM in --------------------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        if self.fatal is not None:
            return
        try:
            msg = table_command_t.decode(data)
            batch = message_to_batch(msg)
        except ValueError as err:
            self.refused += 1
            self.log(f"refused a bad message on {self.command_channel}: {err}")
            return
        if not verify(msg, self.key):
            self._refuse(msg, "not signed with this run's key")
            return
        if msg.timestamp < self.last_stamp:
            self._refuse(msg, "older than the last command accepted (a replay)")
            return
        self.last_stamp = msg.timestamp
        if msg.session != self.session:
            self.session, self.last_seq, self.error = msg.session, 0, ""
            self.trigger_count = msg.trigger_count
            self.sessions += 1
            # Numbered in arrival order; the random 62-bit id shortened to its last 4 hex
            # digits (enough to tell runs apart in a log).
            self.log(f"session {self.sessions} (a new simulation, id ...{msg.session & 0xFFFF:04x}): "
                     "executing its batches")
        try:
            if batch.seq != self.last_seq:
                self.last_seq = batch.seq
                self.batches += 1
                for cmd in batch.commands:
                    self.client.send(cmd)
                    self.commands += 1
            if msg.trigger_count != self.trigger_count:
                self.trigger_count = msg.trigger_count
                self.latched = self.client.latched_position()
        except TableError as err:
            self._failed(err)

    def _refuse(self, msg, why: str) -> None:
        self.refused += 1
        if self.refused & (self.refused - 1) == 0:  # 1, 2, 4, 8, ...: no log flood
            self.log(f"refused {self.refused} command message(s) so far; the last {why} "
                     f"(session id ...{msg.session & 0xFFFF:04x}, {msg.n} commands); key file {self.token_path}")

    def _failed(self, err: TableError) -> None:
        if isinstance(err, TableDisconnectedError):
            self.fatal = err
        if not self.error:
            self.error = str(err)
            self.log(f"error: {err}")

    # -- status out ----------------------------------------------------------------------------
    def poll(self) -> None:
        """Read H, estimate the speed, publish one status."""
        try:
            self.position = self.client.position()
            now = time.monotonic()
            self.readings = trim_window(self.readings + ((now, self.position),), now)
            self.velocity, self.moving = motion_from_readings(self.readings)
        except TableError as err:
            self._failed(err)
        msg = make_status(session=self.session, last_seq=self.last_seq, trigger_count=self.trigger_count,
                          position=self.position, velocity=self.velocity, latched=self.latched,
                          moving=self.moving, error=self.error)
        self.lcm.Publish(self.status_channel, msg.encode(), time.time())
        self.statuses += 1

    def stop(self) -> None:
        self._stop.set()

    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` (or ``duration`` s); raises the vanished-device error."""
        self.log(f"table at {self.url} (H = {rad_to_deg(self.position):.3f} deg); LCM {self.lcm_url}: "
                 f"commands from {self.command_channel}, status on {self.status_channel} at "
                 f"{1 / self.period:g} Hz; Ctrl-C to stop")
        t_end = None if duration is None else time.monotonic() + duration
        next_t = time.monotonic()
        try:
            while not self._stop.is_set() and (t_end is None or time.monotonic() < t_end):
                now = time.monotonic()
                if now >= next_t:
                    self.poll()
                    if self.fatal is not None:
                        raise TableDisconnectedError(f"table-bridge: {self.fatal}; exiting") from self.fatal
                    next_t += self.period
                    if next_t < now:  # fell behind (stalled): no burst of catch-up polls
                        next_t = now + self.period
                wait_ms = int(max(0.0, next_t - time.monotonic()) * 1000)
                self.lcm.HandleSubscriptions(wait_ms)
        finally:
            self.log(f"stopped: {self.sessions} sessions, {self.batches} batches, {self.commands} commands, "
                     f"{self.statuses} status messages, {self.refused} command messages refused")
            self.close()

    def close(self) -> None:
        """Close the serial port and remove this run's key file (if still ours)."""
        self.client.close()
        try:
            if self.token_path.read_text().strip() == self.key.hex():
                self.token_path.unlink()
        except OSError:
            pass


def run_bridge(bridge: TableBridge) -> int:
    """Serve in this thread until SIGINT/SIGTERM."""

    def _on_signal(signum, frame):
        bridge.stop()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        bridge.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0

