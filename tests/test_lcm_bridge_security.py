"""The LCM bridge obeys only the run that holds its key: a forged command from
another process (unsigned, signed with a guessed key, or a genuine message recorded
earlier and replayed) is counted and refused, and the table does not move; the same
batch signed with the key moves it."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

from scancell.diagrams.lcm_table import batch_to_message, channels, read_key, token_file, verify
from scancell.diagrams.lcmtypes import table_command_t
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.emulator import TableEmulator
from scancell.units import deg_to_rad

# A udpm port private to this test file (other test runs share the machine).
LCM_URL = f"udpm://239.255.76.67:{7950 + os.getpid() % 40}?ttl=0"
PREFIX = f"SCANCELL_SECURITY_{os.getpid()}"
REPLAYS = 40

FORGER = r"""
import os, sys, time
from pydrake.lcm import DrakeLcm
from scancell.diagrams.lcm_table import batch_to_message
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
lcm = DrakeLcm(sys.argv[1])
batch = TableCommandBatch(1, (pr.Command("S", 1.5), pr.Command("P", 1.5707963)))
sent = 0
for i, key in enumerate([None, b"\0" * 32, os.urandom(32)]):  # unsigned, guessed keys
    for _ in range(5):
        lcm.Publish(sys.argv[2], batch_to_message(batch, session=99 + i, trigger_count=0, key=key).encode(), time.time())
        sent += 1
        time.sleep(0.01)
if len(sys.argv) > 3:  # a genuine message recorded earlier, replayed argv[4] times
    for _ in range(int(sys.argv[4])):
        lcm.Publish(sys.argv[2], bytes.fromhex(sys.argv[3]), time.time())
        sent += 1
        time.sleep(0.01)
print("sent", sent)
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


def _wait_target(emu, mdeg, timeout=5.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with emu.lock:
            if emu.sim.state.target_mdeg == mdeg:
                break
        time.sleep(0.02)
    with emu.lock:
        return emu.sim.state.target_mdeg


def _forge(command_channel, *extra) -> str:
    proc = subprocess.run([sys.executable, "-c", FORGER, LCM_URL, command_channel, *extra],
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.startswith("sent"), proc.stderr
    return proc.stdout.strip()


def test_forged_command_from_another_process_does_not_move_the_table():
    from pydrake.lcm import DrakeLcm

    command_channel, _ = channels(PREFIX)
    with TableEmulator(record=True) as emu:
        bridge = _start_bridge(emu.url)
        try:
            key_path = token_file(PREFIX)
            assert key_path.exists() and (key_path.parent.stat().st_mode & 0o077) == 0
            assert _forge(command_channel) == "sent 15"
            time.sleep(0.5)
            with emu.lock:
                assert emu.sim.state.target_mdeg == 0 and not emu.sim.state.moving
                ops = {item.op for item, _ in emu.transcript}
            assert ops == {"H", "L"}, ops  # the bridge's own reads only: no S, no P reached the table
            # The same batch signed with this run's key (what the diagram sends) is obeyed.
            lcm, key = DrakeLcm(LCM_URL), read_key(PREFIX)
            first = batch_to_message(TableCommandBatch(1, (pr.Command("S", 1.5), pr.Command("P", deg_to_rad(90.0)))),
                                     session=7, trigger_count=0, key=key)
            assert verify(table_command_t.decode(first.encode()), key)
            for _ in range(5):  # republished, as the diagram does every period (UDP may drop one)
                lcm.Publish(command_channel, first.encode(), time.time())
                time.sleep(0.01)
            assert _wait_target(emu, 90_000) == 90_000
            time.sleep(0.01)
            second = batch_to_message(TableCommandBatch(2, (pr.Command("P", 0.0),)), session=7, trigger_count=0,
                                      key=key)
            for _ in range(5):
                lcm.Publish(command_channel, second.encode(), time.time())
                time.sleep(0.01)
            assert _wait_target(emu, 0) == 0
            # Another process replays the first (genuine, signed) message: refused.  The
            # bridge logs its 1st, 2nd, 4th, ... refusal: 40 replays after <= 30 forged
            # messages make the 32nd one a replay even if UDP drops some under load.
            assert _forge(command_channel, first.encode().hex(), str(REPLAYS)) == f"sent {15 + REPLAYS}"
            time.sleep(0.5)
            assert _wait_target(emu, 0, timeout=0.1) == 0
        finally:
            out = _stop(bridge)
    assert "not signed with this run's key" in out and "(a replay)" in out, out
    # 70 sent by the forger (15, then 15 + 40 replays); UDP may drop a few under load.
    refused = int(re.search(r"(\d+) command messages refused", out).group(1))
    assert 32 <= refused <= 30 + REPLAYS, out
    assert not key_path.exists()  # the bridge removed its key on exit
