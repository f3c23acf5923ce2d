"""The table's C firmware (``hardware/avr/``) on a simulated ATmega2560, coupled to
the table physics.

Three layers, each usable alone:

* :class:`AvrFirmware` -- the MCU in simavr through the harness library
  (``hardware/avr/harness.c``, ctypes): run cycles, UART bytes in/out, the LS7366R
  counter chip's input, the H-bridge duty history, trigger pulses, firmware RAM.
* :class:`AvrTableSim` -- the firmware + :class:`~scancell.hardware.plant.TablePlant`
  (the one motor/gear/encoder model) in lockstep, tick by tick, deterministic: the
  AVR counterpart of :class:`~scancell.hardware.firmware.TableSim`.
* :class:`AvrTableEmulator` -- the device: :class:`AvrTableSim` paced to the wall
  clock behind a pseudo-terminal (``scancell table-emulator --firmware avr``).

Nothing here imports at package import time beyond the standard library and numpy;
the toolchain is needed only when a firmware object is created.  Without it,
:func:`ensure_built` raises :class:`AvrToolchainMissing` naming the Debian packages.

Time base: cycle ``c0 + n * TICK_CYCLES`` is simulation time ``n`` ticks, the
instant the firmware's ``n``-th control interrupt becomes pending; the physics runs
on the same clock, so ``AvrTableSim.time`` has the meaning of ``TableSim.time``.
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import selectors
import shutil
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from .emulator import OUT_CAP, TableEmulator, _Link
from .firmware import TableSim
from .plant import TablePlant
from .table_params import TableParams

AVR_DIR = Path(__file__).resolve().parent / "avr"


def _build_dir() -> Path:
    """hardware/avr/build in a source tree; a per-user cache where the package's
    folder is not writable (an installed wheel)."""
    if os.access(AVR_DIR, os.W_OK):
        return AVR_DIR / "build"
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "scancell" / "avr-build"


BUILD_DIR = _build_dir()
ELF_PATH = BUILD_DIR / "table_firmware.elf"
LIB_PATH = BUILD_DIR / "libavr_table_harness.so"
MCU = "atmega2560"
F_CPU = 16_000_000
REQUIRED_PACKAGES = "gcc-avr avr-libc simavr libsimavr-dev"
_RAM_BASE = 0x800000  # avr-nm's data addresses
_RX_BACKLOG = 256  # host bytes queued ahead of the AVR's UART (~22 ms at 115200)


class AvrToolchainMissing(RuntimeError):
    """The AVR toolchain or simavr is not installed (the message says what to do)."""


def toolchain_problem() -> str | None:
    """None when the firmware and harness can be built here, else why not."""
    missing = [tool for tool in ("avr-gcc", "avr-nm", "avr-objcopy", "make", "cc") if shutil.which(tool) is None]
    if not any(Path(p, "simavr", "sim_avr.h").exists() for p in ("/usr/include", "/usr/local/include")):
        missing.append("simavr headers (sim_avr.h)")
    if not missing:
        return None
    return (f"AVR firmware tests need {', '.join(missing)}: install the Debian packages "
            f"`{REQUIRED_PACKAGES}` (e.g. `sudo apt-get install -y {REQUIRED_PACKAGES}`)")


def build_or_problem() -> str | None:
    """Build if the toolchain is here; else the message saying what to install
    (for command-line tools: print it and exit non-zero)."""
    problem = toolchain_problem()
    if problem is None:
        ensure_built()
    return problem


def ensure_built() -> None:
    """Build the firmware ELF and the harness library (make, incremental)."""
    problem = toolchain_problem()
    if problem is not None:
        raise AvrToolchainMissing(problem)
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["make", "-s", "-C", str(AVR_DIR), "all", f"BUILD={BUILD_DIR}"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"building the AVR firmware failed (make -C {AVR_DIR}):\n{r.stdout}\n{r.stderr}")


_lib = None
_lib_lock = threading.Lock()


def _load_lib():
    global _lib
    with _lib_lock:
        if _lib is not None:
            return _lib
        ensure_built()
        lib = ctypes.CDLL(str(LIB_PATH))
        vp, u64, i32, u8p = ctypes.c_void_p, ctypes.c_uint64, ctypes.c_int, ctypes.POINTER(ctypes.c_uint8)
        sigs = {
            "sc_new": (vp, [ctypes.c_char_p, ctypes.c_char_p]),
            "sc_free": (None, [vp]),
            "sc_cycle": (u64, [vp]),
            "sc_run_until": (i32, [vp, u64, i32]),
            "sc_uart_write": (i32, [vp, ctypes.c_char_p, i32]),
            "sc_uart_pending": (i32, [vp]),
            "sc_uart_read": (i32, [vp, u8p, i32]),
            "sc_set_encoder": (None, [vp, ctypes.c_double, ctypes.c_double, u64]),
            "sc_take_events": (i32, [vp, ctypes.POINTER(u64), ctypes.POINTER(ctypes.c_int16), i32]),
            "sc_duty": (i32, [vp]),
            "sc_trigger_at": (i32, [vp, u64]),
            "sc_last_tick_cycle": (u64, [vp]),
            "sc_fix_uart_frame": (u64, [vp]),
            "sc_ticks_pending": (u64, [vp]),
            "sc_spi_reads": (u64, [vp]),
            "sc_lost": (u64, [vp]),
            "sc_read_ram": (i32, [vp, ctypes.c_uint32, u8p, i32]),
            "sc_write_ram": (i32, [vp, ctypes.c_uint32, ctypes.c_char_p, i32]),
            "sc_ramend": (ctypes.c_uint32, [vp]),
            "sc_state": (i32, [vp]),
        }
        for name, (res, args) in sigs.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
        _lib = lib
        return lib


def firmware_symbols(elf: Path = ELF_PATH) -> dict[str, tuple[int, int]]:
    """Data symbols of the firmware: name -> (RAM address, size in bytes)."""
    out = subprocess.run(["avr-nm", "-S", "--defined-only", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    syms = {}
    for line in out.splitlines():
        m = re.match(r"([0-9a-f]+) ([0-9a-f]+) [bBdD] (\w+)$", line.strip())
        if m:
            addr = int(m.group(1), 16)
            if addr >= _RAM_BASE:
                syms[m.group(3)] = (addr - _RAM_BASE, int(m.group(2), 16))
    return syms


def firmware_constants() -> dict[str, int]:
    """The numeric #defines of the generated header the firmware was built with."""
    text = (AVR_DIR / "table_params.h").read_text()
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"#define (\w+)\s+(-?\d+)L{0,2}\s*$", text, re.M)}


def check_firmware_params(constants: dict, params: TableParams, strict: bool = True) -> None:
    """ValueError unless the firmware's compiled constants are those of ``params``
    (``strict=False``: only the encoder, time base and PWM, so the physics may
    differ from the firmware's model, e.g. a heavier workpiece)."""
    from .avr_header import avr_constants

    want = avr_constants(params)
    names = want if strict else ("COUNTS_PER_TABLE_TURN", "TICK_CYCLES", "LOOP_HZ", "PWM_STEPS")
    diff = [n for n in names if isinstance(want[n], int) and constants.get(n) != want[n]]
    if diff:
        raise ValueError(
            "the firmware was built from other TableParams than the ones given "
            f"(differing: {', '.join(diff[:6])}); regenerate hardware/avr/table_params.h "
            "(python -m scancell.hardware.avr_header) for these parameters and rebuild")


class _quiet_stdout:
    """Silence the process's fd 1 for a moment (C code printing past Python)."""

    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)

    def __exit__(self, *exc):
        os.dup2(self._saved, 1)
        os.close(self._saved)


class AvrFirmware:
    """One simulated ATmega2560 running the table firmware (see module doc)."""

    MAX_EVENTS = 256

    def __init__(self, elf: Path | str = ELF_PATH):
        self._lib = lib = _load_lib()
        self.elf = Path(elf)
        with _quiet_stdout():  # simavr's loader prints "Loaded N .text ..." on fd 1
            self._h = lib.sc_new(str(self.elf).encode(), MCU.encode())
        if not self._h:
            raise RuntimeError(f"simavr could not load {self.elf} as {MCU}")
        self.symbols = firmware_symbols(self.elf)
        self.constants = firmware_constants()
        self.tick_cycles = self.constants["TICK_CYCLES"]
        self._rbuf = (ctypes.c_uint8 * 4096)()
        self._ev_c = (ctypes.c_uint64 * self.MAX_EVENTS)()
        self._ev_d = (ctypes.c_int16 * self.MAX_EVENTS)()
        self._ram = (ctypes.c_uint8 * 16)()

    def close(self) -> None:
        if self._h:
            self._lib.sc_free(self._h)
            self._h = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # --------------------------------------------------------------- running

    @property
    def cycle(self) -> int:
        return self._lib.sc_cycle(self._h)

    def run_until(self, cycle: int, stop_on_tick: bool = False) -> None:
        state = self._lib.sc_run_until(self._h, int(cycle), int(stop_on_tick))
        if state >= 5:  # cpu_Done / cpu_Crashed in simavr's enum
            raise RuntimeError(f"the simulated AVR stopped (simavr state {state}) at cycle {self.cycle}")

    def boot(self, max_cycles: int = 2_000_000) -> int:
        """Run from reset to the first control tick; returns its cycle."""
        self.run_until(self.cycle + max_cycles, stop_on_tick=True)
        if self._lib.sc_ticks_pending(self._h) == 0:
            raise RuntimeError(f"the firmware started no control tick within {max_cycles} cycles")
        # The baud rate is set by now: give the UART the real 8N1 frame (10 bits).
        self.cycles_per_byte = self._lib.sc_fix_uart_frame(self._h)
        return self._lib.sc_last_tick_cycle(self._h)

    # ----------------------------------------------------------------- I/O

    def uart_write(self, data: bytes) -> int:
        return self._lib.sc_uart_write(self._h, data, len(data))

    def uart_pending(self) -> int:
        """Host bytes not yet delivered to the AVR's receiver."""
        return self._lib.sc_uart_pending(self._h)

    def uart_read(self) -> bytes:
        out = bytearray()
        while True:
            n = self._lib.sc_uart_read(self._h, self._rbuf, len(self._rbuf))
            out += bytes(self._rbuf[:n])
            if n < len(self._rbuf):
                return bytes(out)

    def set_encoder(self, counts: float, counts_per_cycle: float, at_cycle: int) -> None:
        self._lib.sc_set_encoder(self._h, float(counts), float(counts_per_cycle), int(at_cycle))

    def take_duty_events(self) -> list[tuple[int, int]]:
        n = self._lib.sc_take_events(self._h, self._ev_c, self._ev_d, self.MAX_EVENTS)
        return [(self._ev_c[i], self._ev_d[i]) for i in range(n)]

    @property
    def duty(self) -> int:
        """H-bridge command now: -255..255 (sign = direction pin)."""
        return self._lib.sc_duty(self._h)

    def trigger_at(self, cycle: int) -> None:
        if not self._lib.sc_trigger_at(self._h, int(cycle)):
            raise RuntimeError("too many trigger pulses queued")

    @property
    def spi_reads(self) -> int:
        return self._lib.sc_spi_reads(self._h)

    def read_bytes(self, addr: int, n: int) -> bytes:
        buf = (ctypes.c_uint8 * n)()
        if self._lib.sc_read_ram(self._h, addr, buf, n) != n:
            raise RuntimeError(f"cannot read {n} bytes at 0x{addr:x}")
        return bytes(buf)

    def write_bytes(self, addr: int, data: bytes) -> None:
        if self._lib.sc_write_ram(self._h, addr, data, len(data)) != len(data):
            raise RuntimeError(f"cannot write {len(data)} bytes at 0x{addr:x}")

    @property
    def ramend(self) -> int:
        return self._lib.sc_ramend(self._h)

    @property
    def stack_pointer(self) -> int:
        sp = self.read_bytes(0x5D, 2)  # SPL, SPH (data space)
        return sp[0] | sp[1] << 8

    def read(self, name: str, signed: bool = True) -> int:
        """A firmware global (by its C name) from the simulated SRAM."""
        addr, size = self.symbols[name]
        n = self._lib.sc_read_ram(self._h, addr, self._ram, size)
        if n != size:
            raise RuntimeError(f"cannot read {name} ({size} bytes at 0x{addr:x})")
        return int.from_bytes(bytes(self._ram[:size]), "little", signed=signed)


@dataclass
class _Pending:
    cycle: int
    kind: str  # "load"
    value: float


class AvrTableSim:
    """The firmware ELF in simavr + :class:`TablePlant`, stepped tick by tick.

    Tick ``k`` (``step``) runs the AVR for one control period from the instant its
    timer interrupt is pending; the duty changes it makes (with their cycle) drive
    the plant over the same period, piecewise constant; then the counter chip is
    given the plant's angle and speed at the period's end.  Between samples the chip
    extrapolates linearly, so a read in the middle of a period (an ``H`` command,
    the trigger latch) sees the angle at that cycle.
    """

    def __init__(self, params: TableParams | None = None, substeps: int = 2, elf: Path | str = ELF_PATH,
                 same_firmware_params: bool = True):
        """``params``: the physics (and, with ``same_firmware_params``, also what the
        firmware must have been generated from: checked against its header).  With
        ``same_firmware_params=False`` the plant may differ from the firmware's model
        (a heavier workpiece, say); only the encoder and the time base must agree."""
        self.params = params or TableParams()
        self.plant = TablePlant(self.params, substeps=substeps)
        self.fw = AvrFirmware(elf)
        k = self.fw.constants
        check_firmware_params(k, self.params, strict=same_firmware_params)
        self.tick_cycles = k["TICK_CYCLES"]
        self.dt = self.tick_cycles / F_CPU
        self._cpr = self.params.mechanics.counts_per_motor_turn / math.tau  # counts per motor rad
        self._vs = self.params.motor.supply_voltage
        self._pwm = self.params.controller.pwm_steps
        self.rad_per_count = self.params.mechanics.rad_per_count
        self._feed_encoder(self.fw.cycle)
        c1 = self.fw.boot()
        # Cycle c0 = time 0; the first tick (pending at c1) is at time dt.
        self.c0 = c1 - self.tick_cycles
        self.tick = 1
        self._duty = 0  # the H-bridge duty at the plant's current instant
        self._feed_encoder(c1)

    # ------------------------------------------------------------ time

    @property
    def time(self) -> float:
        return self.tick * self.dt

    @property
    def cycle(self) -> int:
        """AVR cycle of the plant's current instant (a tick boundary)."""
        return self.c0 + self.tick * self.tick_cycles

    def cycle_at(self, t: float) -> int:
        return self.c0 + round(t * F_CPU)

    def power_up_at(self, table_angle: float) -> None:
        """Put the table at ``table_angle`` (rad) before any command, as if turned
        there by hand after power-up (the counter was cleared at 0): the firmware
        then reads that angle at rest.  Its filtered speed sees the jump for a few
        ticks; the ticks run here until it has decayed."""
        self.plant.set_angle(table_angle)
        self.plant.motor_speed = 0.0
        self._feed_encoder(self.cycle)
        self.step(50)

    def _feed_encoder(self, cycle: int) -> None:
        p = self.plant
        self.fw.set_encoder(p.motor_angle * self._cpr, p.motor_speed * self._cpr / F_CPU, cycle)

    def step(self, n: int = 1) -> None:
        fw, plant, vs, pwm = self.fw, self.plant, self._vs, self._pwm
        for _ in range(n):
            start = self.cycle
            end = start + self.tick_cycles
            fw.run_until(end)
            c, d = start, self._duty
            for ec, ed in fw.take_duty_events():
                if ec > c:
                    plant.step(d * vs / pwm, (ec - c) / F_CPU)
                    c = ec
                d = ed
            if end > c:
                plant.step(d * vs / pwm, (end - c) / F_CPU)
            self._duty = d
            self.tick += 1
            self._feed_encoder(end)

    # Whole ticks by duration / up to a time: TableSim's, on this step().
    run = TableSim.run
    advance_to = TableSim.advance_to

    # --------------------------------------------------------- inputs

    def send(self, data: bytes) -> None:
        """Bytes on the host's TX line (delivered at the firmware's baud rate)."""
        taken = self.fw.uart_write(data)
        if taken != len(data):
            raise RuntimeError("host -> AVR queue full (64 KiB not yet delivered)")

    def receive(self) -> bytes:
        """Bytes the firmware has transmitted since the last call."""
        return self.fw.uart_read()

    def trigger(self, t: float | None = None) -> None:
        """A sync pulse at time ``t`` (default: now); it must not be in the past."""
        self.fw.trigger_at(self.cycle if t is None else max(self.cycle_at(t), self.cycle))

    # --------------------------------------------------------- readouts

    def read(self, name: str) -> int:
        return self.fw.read(name)

    @property
    def duty(self) -> float:
        return self._duty / self._pwm

    @property
    def counts(self) -> int:
        """The firmware's last encoder reading (its tick's counter value)."""
        return self.fw.read("g_counts")

    @property
    def position(self) -> float:
        """Table angle (rad) from the firmware's last reading."""
        return self.counts * self.rad_per_count

    @property
    def latched_position(self) -> float:
        return self.fw.read("g_latched") * self.rad_per_count

    @property
    def speed(self) -> float:
        """The firmware's filtered speed estimate (rad/s)."""
        return self.fw.read("g_speed_q16") / 65536.0 * self.rad_per_count / self.dt

    @property
    def moving(self) -> bool:
        return bool(self.fw.read("g_moving"))

    def close(self) -> None:
        self.fw.close()


class AvrTableEmulator:
    """The table device with the real firmware: :class:`AvrTableSim` paced to the
    wall clock, its UART bridged to a new pseudo-terminal (``url``), sync pulses at
    ``trigger_hz``.  Same API as :class:`~scancell.hardware.emulator.TableEmulator`."""

    def __init__(self, params: TableParams | None = None, *, trigger_hz: float | None = None,
                 substeps: int = 2, poll_s: float = 0.001, max_lag_s: float = 0.25):
        # ``params`` is the table's physics; the firmware has its header's numbers.
        self.sim = AvrTableSim(params, substeps=substeps, same_firmware_params=False)
        self.lock = threading.RLock()
        self.poll_s = poll_s
        self.max_lag_s = max_lag_s
        self.trigger_period = 1.0 / trigger_hz if trigger_hz else None
        self._next_trigger = self.sim.time + self.trigger_period if self.trigger_period else None
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = self.url = os.ttyname(slave)
        # The host side as the Python emulator's: whole reply lines in a queue, the
        # oldest not yet started dropped whole (and counted) past ``out_cap`` bytes.
        self._link = _Link(master, master)
        self._partial = bytearray()  # the firmware's bytes of a reply not yet complete
        self.out_cap = OUT_CAP
        self.dropped_replies = 0
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serving = False
        self._t0: float | None = None
        self.skipped_s = 0.0  # wall time the sim fell behind and skipped (overload)
        self.lines_out = 0

    def sim_time_now(self) -> float:
        if self._t0 is None:
            self._t0 = time.monotonic() - self.sim.time
        return time.monotonic() - self._t0

    def _advance(self) -> None:
        sim = self.sim
        t = self.sim_time_now()
        if t - sim.time > self.max_lag_s:  # overloaded: shift the anchor, do not burst
            lag = t - sim.time - self.poll_s
            self._t0 += lag
            self.skipped_s += lag
            t = sim.time + self.poll_s
        if self.trigger_period is not None:
            while self._next_trigger <= t + sim.dt:
                sim.trigger(self._next_trigger)
                self._next_trigger += self.trigger_period
        while sim.time + sim.dt <= t:
            sim.step()
            data = sim.receive()
            if data:
                self._partial += data
                *lines, rest = bytes(self._partial).split(b"\r")
                self._partial = bytearray(rest)
                for line in lines:
                    self._queue(self._link, line + b"\r")
                self._flush(self._link)

    # The reply queue and its writer: the Python emulator's (same ``out_cap`` and
    # ``dropped_replies``), so both devices lose only whole replies to a host that
    # does not read.
    _queue = TableEmulator._queue
    _flush = TableEmulator._flush

    def trigger(self) -> float:
        with self.lock:
            self._advance()
            self.sim.trigger()
            return self.sim.time

    def position(self) -> float:
        with self.lock:
            self._advance()
            return self.sim.position

    def serve_forever(self) -> None:
        with self.lock:
            self.sim_time_now()
        self._serving = True
        try:
            sel = selectors.DefaultSelector()  # epoll: any descriptor number (select() stops at 1024)
            sel.register(self._wake_r, selectors.EVENT_READ)
            sel.register(self._master, selectors.EVENT_READ)
            while not self._stop.is_set():
                # Read the host only as fast as the AVR's UART takes bytes (its baud
                # rate): the rest waits in the pty, and a host writing a flood blocks
                # as it would on a real serial line.
                want = (selectors.EVENT_READ if self.sim.fw.uart_pending() < _RX_BACKLOG else 0) | (
                    selectors.EVENT_WRITE if self._link.out else 0)
                if want:
                    sel.modify(self._master, want)
                else:
                    sel.unregister(self._master)
                try:
                    events = sel.select(self.poll_s)
                except (OSError, ValueError):
                    events = []
                if not want:
                    sel.register(self._master, selectors.EVENT_READ)
                r = {key.fd for key, mask in events if mask & selectors.EVENT_READ}
                w = any(key.fd == self._master and mask & selectors.EVENT_WRITE for key, mask in events)
                with self.lock:
                    if self._master in r:
                        try:
                            data = os.read(self._master, _RX_BACKLOG)
                        except (BlockingIOError, OSError):
                            data = b""
                        if data:
                            self.sim.send(data)
                    if w:
                        self._flush(self._link)
                    self._advance()
        finally:
            sel.close()
            self._close_fds()
            self._serving = False

    # Thread start / stop: the Python emulator's (same attributes: _thread, _serving,
    # _stop, _wake_w, _close_fds; serve_forever clears _serving when it returns).
    start = TableEmulator.start
    stop = TableEmulator.stop

    def _close_fds(self) -> None:
        for name in ("_master", "_slave", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd is not None and fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, -1)

    def __enter__(self) -> "AvrTableEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.sim.close()


def run_avr_emulator(emu: AvrTableEmulator, out=sys.stdout) -> int:
    """Serve in this thread until SIGINT/SIGTERM (the Python emulator's runner: the
    pty path first); then one line of what the device met."""
    from .emulator import run_emulator

    run_emulator(emu, out)
    sim = emu.sim
    print(f"served {sim.time:.1f} s of AVR time; fell behind and skipped {emu.skipped_s:.2f} s; "
          f"bytes dropped (RX ring full) {sim.read('g_rx_dropped')}, replies dropped (TX ring full) "
          f"{sim.read('g_tx_dropped')}, overlong ticks {sim.read('g_isr_overruns')}", file=out, flush=True)
    return 0
