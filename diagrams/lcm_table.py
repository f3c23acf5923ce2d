"""The table behind ``scancell table-bridge`` as a Drake system: LCM in, LCM out,
the same ``table.*`` ports as the simulated firmware and the serial table.

Two layers, kept apart:

- **translation** (pure functions, no transport): ``TableCommandBatch`` ↔
  ``table_command_t`` and ``table_status_t`` → port values; the bridge uses the
  same functions on its side;
- **transport**: Drake's ``LcmInterfaceSystem`` (without it subscribers never
  receive), ``LcmPublisherSystem`` and ``LcmSubscriberSystem`` on one ``DrakeLcm``,
  plus one thin ``LcmTableTranslator`` LeafSystem, in a sub-diagram that exports
  exactly the ports of ``TableFirmwareSystem`` (``add_lcm_table``).

Messages (``diagrams/lcmtypes/scancell_table.lcm``) on two channels:
``<prefix>_COMMAND`` (diagram → bridge) and ``<prefix>_STATUS`` (bridge → diagram).

Timing: the command message (the planner's latest batch, the trigger count and a
session id) is republished every ``1/status_hz`` s, 1 ms after each multiple of the
period, so a batch planned at a multiple of the period leaves at once (Drake runs a
publish event from the state before the updates of the same instant, hence the 1
ms); the bridge executes each (session, seq) once, so a lost datagram costs one
period, not a command.  The status outputs follow the latest status message (the
subscriber's state: no algebraic loop); with the bridge at ``status_hz`` they are at
most one period old, plus the transport (≈ 0.1 ms on loopback).

Errors: ``add_lcm_table`` waits up to ``BRIDGE_WAIT_S`` for a first status and
raises ValueError naming the channel and URL if none comes (no bridge running) —
at build time, before any motion.  During the run the translator raises
``TableDriverError`` when the bridge reports an error for this session (a rejected
command, a silent or vanished device) or when no new status has arrived for
the scenario's ``stale_after_s`` (the bridge died).
"""

from __future__ import annotations

import dataclasses as dc
import hashlib
import hmac
import os
import random
import secrets
import tempfile
import time
from pathlib import Path

from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from scancell.atomic import write_text
from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.lcmtypes import table_command_t, table_status_t
from scancell.diagrams.scenario import LcmTable
from scancell.diagrams.serial_table import IO_LEAD_S
from scancell.diagrams.table_contract import COMMAND, OUTPUT_PORTS, TRIGGER, TableDriverError
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr

# How long add_lcm_table waits for the bridge's first status (s).
BRIDGE_WAIT_S = 3.0
# How often the translator checks the status for errors and staleness (s).
CHECK_PERIOD_S = 0.05


def channels(prefix: str) -> tuple[str, str]:
    """(command channel, status channel) of a channel prefix."""
    return f"{prefix}_COMMAND", f"{prefix}_STATUS"


def now_us() -> int:
    return int(time.time() * 1e6)


# -- the bridge's per-run key: commands are authenticated ----------------------------------
TOKEN_FILE_ENV = "SCANCELL_TABLE_TOKEN_FILE"
KEY_BYTES = 32


def token_dir() -> Path:
    """The user's private folder for key files: ``$XDG_RUNTIME_DIR/scancell`` or
    ``<tmp>/scancell-<uid>``, mode 0700 (refused if another user owns it or it is
    readable by others)."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    d = Path(base) / "scancell" if base else Path(tempfile.gettempdir()) / f"scancell-{os.getuid()}"
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = d.stat()
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise ValueError(f"key folder {d} must belong to you with mode 0700 "
                         f"(owner uid {st.st_uid}, mode {oct(st.st_mode & 0o777)}): fix or remove it")
    return d


def token_file(prefix: str) -> Path:
    """Where the bridge serving ``prefix`` keeps its key (``$SCANCELL_TABLE_TOKEN_FILE``
    overrides)."""
    override = os.environ.get(TOKEN_FILE_ENV)
    return Path(override) if override else token_dir() / f"{prefix}.key"


def write_key(prefix: str) -> tuple[bytes, Path]:
    """A fresh random key for a bridge run, written (hex) to its key file in the 0700
    folder, so only this user can read it."""
    key = secrets.token_bytes(KEY_BYTES)
    path = token_file(prefix)
    write_text(path, key.hex() + "\n")
    return key, path


def read_key(prefix: str) -> bytes:
    """The key of the bridge serving ``prefix`` (ValueError naming the file)."""
    path = token_file(prefix)
    try:
        text = path.read_text().strip()
    except OSError as err:
        raise ValueError(f"table: !LcmTable: cannot read the bridge's key {path}: {err.strerror}: is "
                         f"`scancell table-bridge --channel-prefix {prefix}` running as this user?") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ValueError(f"table: !LcmTable: key file {path}: not a {KEY_BYTES}-byte hex key")
    return key


def _mac(msg: table_command_t, key: bytes) -> list[int]:
    saved, msg.auth = msg.auth, [0] * KEY_BYTES
    try:
        digest = hmac.new(key, msg.encode(), hashlib.sha256).digest()
    finally:
        msg.auth = saved
    return [b - 256 if b > 127 else b for b in digest]  # int8_t on the wire


def sign(msg: table_command_t, key: bytes) -> table_command_t:
    """Set ``msg.auth`` to its HMAC-SHA256 under ``key``."""
    msg.auth = _mac(msg, key)
    return msg


def verify(msg: table_command_t, key: bytes) -> bool:
    """Whether ``msg.auth`` is the HMAC of ``msg`` under ``key`` (constant time)."""
    want = bytes(b & 0xFF for b in _mac(msg, key))
    got = bytes(b & 0xFF for b in msg.auth)
    return hmac.compare_digest(want, got)


def batch_to_message(batch: TableCommandBatch, session: int, trigger_count: int,
                     timestamp: int | None = None, key: bytes | None = None) -> table_command_t:
    """The command message of a batch, signed with ``key`` if given."""
    msg = table_command_t()
    msg.timestamp = now_us() if timestamp is None else int(timestamp)
    msg.session, msg.seq, msg.trigger_count = int(session), int(batch.seq), int(trigger_count)
    msg.n = len(batch.commands)
    msg.ops = [ord(c.op) for c in batch.commands]
    msg.values = [0.0 if c.value is None else float(c.value) for c in batch.commands]
    return sign(msg, key) if key is not None else msg


def message_to_batch(msg: table_command_t) -> TableCommandBatch:
    """The batch a command message carries (ValueError on an unknown op)."""
    if not (msg.n == len(msg.ops) == len(msg.values)):
        raise ValueError(f"table_command_t: n = {msg.n} but {len(msg.ops)} ops, {len(msg.values)} values")
    cmds = []
    for op, v in zip(msg.ops, msg.values):
        letter = chr(op & 0xFF)
        if letter in pr.VALUE_OPS:
            cmds.append(pr.Command(letter, float(v)))
        elif letter in pr.NO_VALUE_OPS:
            cmds.append(pr.Command(letter))
        else:
            raise ValueError(f"table_command_t: unknown op {op!r}")
    return TableCommandBatch(int(msg.seq), tuple(cmds))


def make_status(*, session: int, last_seq: int, trigger_count: int, position: float, velocity: float,
                latched: float, moving: bool, error: str = "", timestamp: int | None = None) -> table_status_t:
    msg = table_status_t()
    msg.timestamp = now_us() if timestamp is None else int(timestamp)
    msg.session, msg.last_seq, msg.trigger_count = int(session), int(last_seq), int(trigger_count)
    msg.position, msg.velocity, msg.latched = float(position), float(velocity), float(latched)
    msg.moving, msg.error = bool(moving), str(error)
    return msg


def status_values(msg: table_status_t) -> tuple[float, float, float, float]:
    """(position, velocity, latched, moving) of a status, in OUTPUT_PORTS order."""
    return msg.position, msg.velocity, msg.latched, float(msg.moving)


# -- the translator system --------------------------------------------------------------------
@dc.dataclass(frozen=True)
class _LcmMemory:
    session: int = 0
    last_stamp: int = 0  # timestamp of the newest status seen
    seen_at: float = 0.0  # simulated time it was first seen


class LcmTableTranslator(CellLeafSystem):
    """Batches to command messages, status messages to the table ports.

    .. pydrake_system::

        name: LcmTableTranslator
        input_ports:
        - table.command
        - table.trigger
        - lcm.status
        output_ports:
        - lcm.command
        - table.position_measured
        - table.velocity_measured
        - table.position_latched
        - table.moving

    ``lcm.status`` is a ``table_status_t`` (from an ``LcmSubscriberSystem``),
    ``lcm.command`` a ``table_command_t`` (to an ``LcmPublisherSystem``).  The table
    outputs depend on ``lcm.status`` only; the session id is drawn anew at each
    initialization (each simulation), so the bridge tells runs apart.
    """

    def __init__(self, status_channel: str = "", lcm_url: str = "", key: bytes | None = None,
                 stale_after_s: float = LcmTable.stale_after_s):
        super().__init__()
        self._stale_after_s = float(stale_after_s)  # no new status for this long stops the run
        self._where = f"table-bridge on {status_channel!r} ({lcm_url})"
        self._key = key  # the bridge's per-run key: every command is signed with it
        self._mem = self.DeclareAbstractState(AbstractValue.Make(_LcmMemory()))
        self._command_port = self.DeclareAbstractInputPort(COMMAND, AbstractValue.Make(TableCommandBatch()))
        self._trigger_port = self.DeclareVectorInputPort(TRIGGER, 1)
        self._status_port = self.DeclareAbstractInputPort("lcm.status", AbstractValue.Make(table_status_t()))
        self.DeclareAbstractOutputPort(
            "lcm.command", lambda: AbstractValue.Make(table_command_t()), self._calc_command,
            prerequisites_of_calc={self._command_port.ticket(), self._trigger_port.ticket(),
                                   self.abstract_state_ticket(self._mem)})
        for i, name in enumerate(OUTPUT_PORTS):
            self.DeclareVectorOutputPort(
                name, 1, lambda c, o, i=i: o.SetAtIndex(0, status_values(self._status_port.Eval(c))[i]),
                prerequisites_of_calc={self._status_port.ticket()})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._new_session)
        self.DeclarePeriodicUnrestrictedUpdateEvent(CHECK_PERIOD_S, 0.0, self._check)

    def _calc_command(self, context, out):
        mem = context.get_abstract_state(self._mem).get_value()
        trig = int(self._trigger_port.Eval(context)[0])
        out.set_value(batch_to_message(self._command_port.Eval(context), mem.session, trig, key=self._key))

    def _new_session(self, context, state):
        msg = self._status_port.Eval(context)
        state.get_mutable_abstract_state(self._mem).set_value(
            _LcmMemory(session=random.getrandbits(62) + 1, last_stamp=msg.timestamp, seen_at=context.get_time()))

    def _check(self, context, state):
        mem = context.get_abstract_state(self._mem).get_value()
        msg = self._status_port.Eval(context)
        t = context.get_time()
        if msg.error and msg.session == mem.session:
            raise TableDriverError(f"{self._where} reports: {msg.error} (t = {t:.3f} s); the scan stops")
        if msg.timestamp != mem.last_stamp:
            state.get_mutable_abstract_state(self._mem).set_value(dc.replace(mem, last_stamp=msg.timestamp, seen_at=t))
        elif t - mem.seen_at > self._stale_after_s:
            raise TableDriverError(f"no status from {self._where} for {t - mem.seen_at:.2f} s (t = {t:.3f} s): "
                                   "did the bridge stop? the scan stops")

    def session(self, context) -> int:
        return context.get_abstract_state(self._mem).get_value().session


# -- transport --------------------------------------------------------------------------------
def wait_for_status(lcm: DrakeLcm, subscriber, timeout: float, where: str) -> None:
    """Handle LCM until ``subscriber`` holds a first status, else ValueError."""
    deadline = time.monotonic() + timeout
    # (WaitForMessage only waits on the handler; HandleSubscriptions runs it.  Its
    # timeout must be positive: a non-positive one waits forever.)
    while subscriber.WaitForMessage(0, timeout=1e-4) == 0:
        left = deadline - time.monotonic()
        if left <= 0:
            raise ValueError(f"table: !LcmTable: no status from {where} within {timeout:g} s: is "
                             "`scancell table-bridge` running with the same --lcm-url and --channel-prefix?")
        lcm.HandleSubscriptions(int(max(1, min(50, left * 1000))))


def add_lcm_table(builder: DiagramBuilder, config: LcmTable, lcm, where: str = "", name: str = "table"):
    """Add the LCM table (a sub-diagram with the ``table.*`` ports) to ``builder``
    and return it.  ``lcm``: the bus's DrakeLcm, owned by the diagram (the builder's
    ``ApplyLcmBusConfig`` adds the LcmInterfaceSystem that pumps it); ``where`` names
    the bus in messages.  Waits for the bridge's first status (ValueError if none)."""
    if not config.status_hz > 0:
        raise ValueError(f"table: !LcmTable status_hz must be > 0, got {config.status_hz!r}")
    command_channel, status_channel = channels(config.channel_prefix)
    sub = DiagramBuilder()
    period = 1.0 / config.status_hz
    publisher = sub.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        command_channel, table_command_t, lcm, publish_period=period, publish_offset=min(IO_LEAD_S, period / 4)))
    subscriber = sub.AddNamedSystem("status_subscriber", LcmSubscriberSystem.Make(status_channel, table_status_t, lcm))
    wait_for_status(lcm, subscriber, BRIDGE_WAIT_S, f"table-bridge on {status_channel!r} ({where})")
    # The bridge wrote its key when it started: commands not signed with it are refused.
    key = read_key(config.channel_prefix)
    translator = sub.AddNamedSystem("translator", LcmTableTranslator(status_channel, where, key, config.stale_after_s))
    sub.Connect(subscriber.get_output_port(), translator.GetInputPort("lcm.status"))
    sub.Connect(translator.GetOutputPort("lcm.command"), publisher.get_input_port())
    for port in (COMMAND, TRIGGER):
        sub.ExportInput(translator.GetInputPort(port), port)
    for port in OUTPUT_PORTS:
        sub.ExportOutput(translator.GetOutputPort(port), port)
    diagram = sub.Build()
    diagram.set_name("lcm_table")
    return builder.AddNamedSystem(name, diagram)
