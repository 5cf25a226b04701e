"""The fleet emulator's commands in (`bench.fleet_emulator.CommandInbox`, one key per robot): each emulator
process's robots' ids carry its number (`robot_ids`), so one key expression (`cmd_expr`) takes exactly its own
robots' commands, each on its own ``lodestar/cmd/{robot}``; the inbox puts each on its robot's row, stamped
when taken, and its thread ends with the session."""

from __future__ import annotations

import time

import zenoh

from bench import fleet_emulator as fe
from clients import protocol as wire
from clients.zenoh_config import make_config


def test_each_processes_key_expression_matches_its_own_robots_commands_only():
    for k_procs in (1, 2, 3, 11, 12):  # 11 and 12: e1- against e10- and e11-
        ids = fe.robot_ids(130, k_procs)
        assert len(set(ids)) == 130
        exprs = [zenoh.KeyExpr(fe.cmd_expr(k)) for k in range(k_procs)]
        for i, rid in enumerate(ids):
            key = zenoh.KeyExpr(wire.cmd_key(rid))
            hits = [k for k, e in enumerate(exprs) if e.intersects(key)]
            assert hits == [i % k_procs], (rid, hits)
        for k in range(k_procs):  # the process's shard is exactly the robots its expression matches
            assert [ids[i] for i in fe.shard(130, k, k_procs)] == \
                [rid for rid in ids if exprs[k].intersects(zenoh.KeyExpr(wire.cmd_key(rid)))]
    assert fe.robot_ids(3) == ["b0000", "b0001", "b0002"]  # batched fleets keep the plain ids


def test_the_inbox_puts_each_command_on_its_robots_row_and_takes_no_other_process_s():
    ids = fe.robot_ids(10, 2)
    mine = ids[1::2]  # process 1 of 2
    inbox: list = []
    with zenoh.open(make_config("peer")) as s:
        got = fe.CommandInbox(s, 1, mine, inbox)
        t0 = time.time()
        for seq, rid in enumerate(ids, start=1):  # every robot of both processes, seq = its index + 1
            s.put(wire.cmd_key(rid), wire.Command(t0, 0.1, 0.0, 0.0, 0.0, seq).encode())
        s.put(f"{wire.CMD_PREFIX}/e1-nobody", b"{}")  # under the prefix, not one of its robots
        end = time.monotonic() + 10.0
        while (len(inbox) < len(mine) or got.foreign < 1) and time.monotonic() < end:
            time.sleep(0.01)
        t1 = time.time()
        assert got.foreign == 1
        assert sorted(j for _, j, _ in inbox) == list(range(len(mine)))
        for at, j, payload in inbox:
            assert wire.Command.decode(payload).seq == 2 * j + 2  # robot 2j+1's command on its row j
            assert t0 <= at <= t1
    got.join(5.0)
    assert not got._thread.is_alive()  # the session closed: its FIFO too, and the thread left recv
    assert len(inbox) == len(mine)
