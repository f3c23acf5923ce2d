"""The LCM bridge obeys only the run that holds its token: a forged command from
another process (no token, a guessed one, a replayed message of an old run) is
counted and refused, and the table does not move; the same batch with the token
moves it."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from scancell.diagrams.lcm_table import batch_to_message, channels, read_token, token_file
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.emulator import TableEmulator
from scancell.units import deg_to_rad

# A udpm port private to this test file (other test runs share the machine).
LCM_URL = f"udpm://239.255.76.67:{7950 + os.getpid() % 40}?ttl=0"
PREFIX = f"SCANCELL_SECURITY_{os.getpid()}"

FORGER = r"""
import sys, time
from pydrake.lcm import DrakeLcm
from scancell.diagrams.lcm_table import batch_to_message
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
lcm = DrakeLcm(sys.argv[1])
batch = TableCommandBatch(1, (pr.Command("S", 1.5), pr.Command("P", 1.5707963)))
for i, token in enumerate([0, 1, 12345, 2**62]):
    for _ in range(5):
        lcm.Publish(sys.argv[2], batch_to_message(batch, session=99 + i, trigger_count=0, token=token).encode(), time.time())
        time.sleep(0.01)
print("sent 20")
"""


def _start_bridge(url):
    cmd = [sys.executable, "-m", "scancell.cli", "table-bridge", "--url", url, "--lcm-url", LCM_URL,
           "--channel-prefix", PREFIX, "--status-hz", "50"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "table at" not in line:
        raise RuntimeError(f"table-bridge did not start: {line}{proc.communicate(timeout=10)[0]}")
    return proc


def _stop(proc) -> str:
    if proc.poll() is None:
        proc.terminate()
    return proc.communicate(timeout=20)[0]


def test_forged_command_from_another_process_does_not_move_the_table():
    from pydrake.lcm import DrakeLcm

    command_channel, _ = channels(PREFIX)
    with TableEmulator(record=True) as emu:
        bridge = _start_bridge(emu.url)
        try:
            token_path = token_file(PREFIX)
            assert token_path.exists() and (token_path.parent.stat().st_mode & 0o077) == 0
            forger = subprocess.run([sys.executable, "-c", FORGER, LCM_URL, command_channel],
                                    capture_output=True, text=True, timeout=120)
            assert forger.stdout.strip() == "sent 20", forger.stderr
            time.sleep(0.5)
            with emu.lock:
                assert emu.sim.state.target_mdeg == 0 and not emu.sim.state.moving
            with emu.lock:
                ops = {item.op for item, _ in emu.transcript}
            assert ops == {"H", "L"}, ops  # the bridge's own reads only: no S, no P reached the table
            # The same batch with this run's token (what the diagram sends) is obeyed.
            lcm = DrakeLcm(LCM_URL)
            batch = TableCommandBatch(1, (pr.Command("S", 1.5), pr.Command("P", deg_to_rad(90.0))))
            msg = batch_to_message(batch, session=7, trigger_count=0, token=read_token(PREFIX))
            lcm.Publish(command_channel, msg.encode(), time.time())
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                with emu.lock:
                    if emu.sim.state.target_mdeg == 90_000:
                        break
                time.sleep(0.02)
            with emu.lock:
                assert emu.sim.state.target_mdeg == 90_000
        finally:
            out = _stop(bridge)
    assert "command message(s) without this run's token" in out, out
    assert "20 command messages refused" in out, out
    assert not token_path.exists()  # the bridge removed its token on exit
