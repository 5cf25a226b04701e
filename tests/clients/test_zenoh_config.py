"""The shared Zenoh config builder: values, argument parsing, and real sessions built from it."""

from __future__ import annotations

import argparse
import json
import time

import pytest
import zenoh

from clients.zenoh_config import (
    DEFAULT_ENDPOINT,
    RECONNECT,
    add_zenoh_arguments,
    config_from_args,
    free_port,
    make_config,
    node_config,
)


def get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def test_defaults_are_peer_mode_without_multicast():
    conf = make_config()
    assert get(conf, "mode") == "peer"
    assert get(conf, "scouting/multicast/enabled") is False


def test_mode_endpoints_and_extra_settings():
    conf = make_config("router", connect=["tcp/127.0.0.1:1"], listen=["tcp/127.0.0.1:2"], multicast=True,
                       extra={"transport/link/tx/lease": 2000})
    assert get(conf, "mode") == "router"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:2"]
    assert get(conf, "scouting/multicast/enabled") is True
    assert get(conf, "transport/link/tx/lease") == 2000


def test_file_is_loaded_first_and_arguments_override_it(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:9"] }, '
                 '/* comment */ transport: { link: { tx: { lease: 3000 } } } }')
    conf = make_config("peer", config_file=f)
    assert get(conf, "mode") == "peer"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    assert get(conf, "transport/link/tx/lease") == 3000


def test_quick_reconnection_unless_the_file_sets_its_own(tmp_path):
    # Zenoh's own schedule grows to seconds: a router restart would reach its clients seconds late
    assert get(make_config("client", connect=["tcp/127.0.0.1:1"]), "connect/retry") == RECONNECT
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { retry: { period_init_ms: 500, period_max_ms: 8000 } } }')
    assert get(make_config(None, config_file=f), "connect/retry")["period_max_ms"] == 8000


def test_bad_inputs_raise_value_errors_naming_them(tmp_path):
    with pytest.raises(ValueError, match="unknown Zenoh mode 'server'"):
        make_config("server")
    with pytest.raises(ValueError, match="cannot read Zenoh config file"):
        make_config(config_file=tmp_path / "missing.json5")
    with pytest.raises(ValueError, match="bad Zenoh setting"):
        make_config(extra={"no/such/setting": 1})


def test_argparse_helper():
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    conf = config_from_args(p.parse_args([]))
    assert get(conf, "mode") == "client" and get(conf, "connect/endpoints") == [DEFAULT_ENDPOINT]
    conf = config_from_args(p.parse_args(["--mode", "peer", "--listen", "tcp/127.0.0.1:5", "--multicast"]))
    assert get(conf, "mode") == "peer" and get(conf, "listen/endpoints") == ["tcp/127.0.0.1:5"]
    assert get(conf, "scouting/multicast/enabled") is True
    conf = config_from_args(p.parse_args(["--connect", "tcp/127.0.0.1:6", "--connect", "tcp/127.0.0.1:7"]))
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:6", "tcp/127.0.0.1:7"]


def _file(tmp_path, mode: str, key: str, endpoint: str):
    f = tmp_path / f"{mode}.json5"
    f.write_text(json.dumps({"mode": mode, key: {"endpoints": [endpoint]}}))
    return f


def test_a_config_file_decides_unless_flags_say_otherwise(tmp_path, monkeypatch):
    client = _file(tmp_path, "client", "connect", "tls/127.0.0.1:9")
    router = _file(tmp_path, "router", "listen", "tls/127.0.0.1:8")
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    # --zenoh-config alone: the file's mode and endpoints (no default endpoint forced in)
    conf = config_from_args(p.parse_args(["--zenoh-config", str(client)]))
    assert get(conf, "mode") == "client" and get(conf, "connect/endpoints") == ["tls/127.0.0.1:9"]
    # LODESTAR_ZENOH_CONFIG is the default of --zenoh-config
    monkeypatch.setenv("LODESTAR_ZENOH_CONFIG", str(client))
    conf = config_from_args(p.parse_args([]))
    assert get(conf, "connect/endpoints") == ["tls/127.0.0.1:9"]
    conf = config_from_args(p.parse_args(["--connect", "tcp/127.0.0.1:6"]))
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:6"]
    monkeypatch.delenv("LODESTAR_ZENOH_CONFIG")
    # the controller node's rule
    conf = node_config()
    assert get(conf, "mode") == "router" and get(conf, "listen/endpoints") == [DEFAULT_ENDPOINT]
    conf = node_config(config_file=router)
    assert get(conf, "mode") == "router" and get(conf, "listen/endpoints") == ["tls/127.0.0.1:8"]
    conf = node_config(config_file=client)
    assert get(conf, "mode") == "client" and get(conf, "connect/endpoints") == ["tls/127.0.0.1:9"]
    conf = node_config(connect=["tcp/127.0.0.1:5"], config_file=router)
    assert get(conf, "mode") == "client" and get(conf, "connect/endpoints") == ["tcp/127.0.0.1:5"]
    conf = node_config(listen=["tcp/127.0.0.1:4"], config_file=router, extra={"transport/link/tx/lease": 900})
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:4"]
    assert get(conf, "transport/link/tx/lease") == 900


@pytest.mark.timeout(30)
def test_a_router_and_two_clients_built_here_exchange_a_message():
    ep = f"tcp/127.0.0.1:{free_port()}"
    got: list[bytes] = []
    with zenoh.open(make_config("router", listen=[ep])), \
            zenoh.open(make_config("client", connect=[ep])) as a, \
            zenoh.open(make_config("client", connect=[ep])) as b:
        sub = b.declare_subscriber("lodestar/test/*", lambda s: got.append(s.payload.to_bytes()))
        pub = a.declare_publisher("lodestar/test/x")
        end = time.monotonic() + 10
        while not got and time.monotonic() < end:
            pub.put(b"hello")
            time.sleep(0.05)
        sub.undeclare()
    assert got and got[0] == b"hello"
