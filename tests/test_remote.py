"""Websocket policy serving on loopback: openpi wire format, errors, timeouts, closed loop."""

import socket
import threading
import time
import urllib.request

import numpy as np
import pytest
from websockets.sync.client import connect

from uniwam_sim.evaluate import EvalConfig, evaluate
from uniwam_sim.policies import ZeroPolicy, resolve
from uniwam_sim.remote import PolicyServer, WebsocketPolicy, packb, unpackb


@pytest.fixture
def zero_server():
    srv = PolicyServer(ZeroPolicy, port=0).start()
    yield srv
    srv.stop()


def test_codec_roundtrip_numpy():
    msg = {"images": {"nav": np.arange(24, dtype=np.uint8).reshape(2, 4, 3)}, "state": np.float32([1.5, -2]),
           "n": np.int64(7), "instruction": "go"}
    out = unpackb(packb(msg))
    np.testing.assert_array_equal(out["images"]["nav"], msg["images"]["nav"])
    assert out["state"].dtype == np.float32 and out["n"] == 7 and out["instruction"] == "go"
    with pytest.raises(TypeError):
        packb({"x": np.array([object()])})


def test_metadata_on_connect_action_reply_and_healthz(zero_server):
    uri = f"ws://127.0.0.1:{zero_server.port}"
    pol = WebsocketPolicy(uri)
    assert pol.metadata["name"] == "zero" and pol.metadata["interface"] == "pose"
    act = pol.infer({"images": {"nav": np.zeros((4, 4, 3), np.uint8)}, "state": np.zeros(16, np.float32),
                     "instruction": "x"})
    assert act["nav"].shape == (32, 3) and act["nav"].dtype == np.float32
    assert "server_timing" not in act and pol.last_server_timing["infer_ms"] >= 0
    pol.reset()
    with urllib.request.urlopen(f"http://127.0.0.1:{zero_server.port}/healthz", timeout=5) as r:
        assert r.status == 200


def test_openpi_client_roundtrip(zero_server):
    openpi = pytest.importorskip("openpi_client.websocket_client_policy")
    client = openpi.WebsocketClientPolicy(host="127.0.0.1", port=zero_server.port)
    assert client.get_server_metadata()["name"] == "zero"
    act = client.infer({"images": {"nav": np.zeros((8, 8, 3), np.uint8)}, "state": np.zeros(16, np.float32),
                        "instruction": "go to the sink"})
    np.testing.assert_array_equal(act["nav"], np.zeros((32, 3), np.float32))


def test_malformed_frames_get_errors_and_server_keeps_serving(zero_server):
    uri = f"ws://127.0.0.1:{zero_server.port}"
    with connect(uri) as bad, connect(uri) as good:
        unpackb(bad.recv())
        unpackb(good.recv())
        bad.send(b"\xc1\xff not msgpack")
        assert isinstance(bad.recv(timeout=5), str)
        bad.send(packb([1, 2, 3]))
        assert "dict" in bad.recv(timeout=5)
        bad.send("text frame")
        assert "binary" in bad.recv(timeout=5)
        good.send(packb({"state": np.zeros(3)}))
        assert unpackb(good.recv(timeout=5))["nav"].shape == (32, 3)
        bad.send(packb({"state": np.zeros(3)}))  # the bad client's connection still works too
        assert unpackb(bad.recv(timeout=5))["nav"].shape == (32, 3)


def test_oversized_message_is_refused(zero_server):
    small = PolicyServer(ZeroPolicy, port=0, max_message_bytes=1024).start()
    try:
        pol = WebsocketPolicy(f"ws://127.0.0.1:{small.port}")
        with pytest.raises(ConnectionError):
            pol.infer({"blob": np.zeros(10_000, np.uint8)})
    finally:
        small.stop()


class _Slow(ZeroPolicy):
    def infer(self, obs):
        time.sleep(2.0)
        return super().infer(obs)


def test_client_timeout_and_disconnect_raise_clearly():
    srv = PolicyServer(_Slow, port=0).start()
    try:
        pol = WebsocketPolicy(f"ws://127.0.0.1:{srv.port}", timeout_s=0.3)
        with pytest.raises(TimeoutError, match="did not answer"):
            pol.infer({"state": np.zeros(2)})
    finally:
        srv.stop()
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match="cannot reach"):
        WebsocketPolicy(f"ws://127.0.0.1:{port}", connect_timeout_s=1)


class _Echo(ZeroPolicy):
    """Tags each action with the request's ``"i"``, so a reply can be matched to its request."""

    def infer(self, obs):
        return super().infer(obs) | {"i": int(obs["i"])}


def test_late_metadata_is_dropped_not_read_as_the_next_reply():
    made = []

    def factory():  # the reconnect's policy loads slowly: metadata 0.8 s late for a 0.3 s connect timeout
        made.append(1)
        if len(made) == 2:
            time.sleep(0.8)
        return _Echo()

    srv = PolicyServer(factory, port=0).start()
    try:
        pol = WebsocketPolicy(f"ws://127.0.0.1:{srv.port}", connect_timeout_s=0.3)
        pol.close()
        with pytest.raises(ConnectionError) as err:
            pol.infer({"i": 1})
        time.sleep(0.8)  # the late metadata has been sent on the dropped socket by now
        assert pol.infer({"i": 2}).get("i") == 2  # not the metadata ...
        assert pol.infer({"i": 3}).get("i") == 3  # ... nor the previous reply
        pol.reset()
        assert "sent no metadata within 0.3 s" in str(err.value)
    finally:
        srv.stop()


def test_failing_factory_and_bad_handshake_raise_connection_error():
    def factory():
        raise RuntimeError("no checkpoint at /ckpt/missing")

    srv = PolicyServer(factory, port=0).start()
    try:
        with pytest.raises(ConnectionError, match="refused the connection:\nRuntimeError: no checkpoint at /ckpt/missing"):
            WebsocketPolicy(f"ws://127.0.0.1:{srv.port}", connect_timeout_s=2)
        with pytest.raises(ConnectionError, match="cannot reach"):  # /healthz answers 200, not a websocket upgrade
            WebsocketPolicy(f"ws://127.0.0.1:{srv.port}/healthz", connect_timeout_s=2)
    finally:
        srv.stop()


class _BadAction(ZeroPolicy):
    def infer(self, obs):
        return {"nav": np.array([object()])} if "bad" in obs else super().infer(obs)


def test_unserialisable_action_is_an_error_reply_and_the_connection_stays_usable():
    srv = PolicyServer(_BadAction, port=0).start()
    try:
        pol = WebsocketPolicy(f"ws://127.0.0.1:{srv.port}")
        ws = pol._ws
        with pytest.raises(RuntimeError, match="TypeError: cannot send arrays of dtype object"):
            pol.infer({"bad": 1})
        assert pol.infer({"state": np.zeros(2)})["nav"].shape == (32, 3)
        assert pol._ws is ws  # same connection, not a reconnect
    finally:
        srv.stop()


def test_first_frame_must_be_metadata_and_reset_reply_must_be_ok():
    from websockets.sync.server import serve

    def handler(ws):  # not a PolicyServer: a list for metadata on /list, an action for every reply
        ws.send(packb([1, 2]) if ws.request.path == "/list" else packb({"name": "raw"}))
        for _ in ws:
            ws.send(packb({"nav": np.zeros((1, 3), np.float32)}))

    srv = serve(handler, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        uri = f"ws://127.0.0.1:{srv.socket.getsockname()[1]}"
        with pytest.raises(ConnectionError, match="sent list .* expected the metadata dict"):
            WebsocketPolicy(uri + "/list", connect_timeout_s=2)
        pol = WebsocketPolicy(uri, connect_timeout_s=2)
        assert pol.metadata["name"] == "raw"
        with pytest.raises(ConnectionError, match="answered reset with .*expected \\{'ok': True\\}"):
            pol.reset()
        assert pol._ws is None
    finally:
        srv.shutdown()


def test_expert_over_websocket_matches_in_process(tmp_path):
    srv = PolicyServer(lambda: resolve("expert"), port=0).start()
    try:
        kw = dict(episodes=1, seed=21, video_episodes=())
        local = evaluate(EvalConfig(policy="expert", **kw), tmp_path / "l", progress=False)
        remote = evaluate(EvalConfig(policy=f"ws://127.0.0.1:{srv.port}", **kw), tmp_path / "r", progress=False)
    finally:
        srv.stop()
    a, b = local["episodes"][0], remote["episodes"][0]
    assert a["stop_reason"] == b["stop_reason"] == "stop_rule"
    assert b["E_pos_cm"] == pytest.approx(a["E_pos_cm"], abs=1e-3)


def test_zmq_adapter_roundtrip_errors_and_closed_loop(tmp_path):
    from uniwam_sim.zmq_adapter import ZmqPolicy, ZmqPolicyServer

    srv = ZmqPolicyServer(resolve("expert"), port=0).start()
    try:
        uri = f"zmq://127.0.0.1:{srv.port}"
        pol = ZmqPolicy(uri)
        assert pol.metadata["name"] == "expert" and pol.metadata["privileged"] is True
        with pytest.raises(RuntimeError, match="privileged"):
            pol.infer({"state": np.zeros(3)})  # the expert's own error comes back as a reply
        import zmq

        raw = zmq.Context.instance().socket(zmq.REQ)
        raw.connect(f"tcp://127.0.0.1:{srv.port}")
        raw.send(b"\xc1 garbage")
        assert "error" in unpackb(raw.recv())
        raw.close(0)
        res = evaluate(EvalConfig(policy=uri, episodes=1, seed=21, video_episodes=()), tmp_path, progress=False)
        assert res["episodes"][0]["stop_reason"] == "stop_rule" and res["episodes"][0]["E_pos_cm"] < 3
    finally:
        srv.stop()


class _StallsOnce(ZeroPolicy):
    """Stalls the very first request of the server's life, then answers at once."""

    stalled = False

    def infer(self, obs):
        if not _StallsOnce.stalled:
            _StallsOnce.stalled = True
            time.sleep(1.5)
        return super().infer(obs)


def test_timeout_fails_that_episode_and_the_evaluation_goes_on(tmp_path):
    srv = PolicyServer(_StallsOnce, port=0).start()
    try:
        res = evaluate(EvalConfig(policy=f"ws://127.0.0.1:{srv.port}?timeout=0.5", episodes=2, seed=1, video_episodes=()),
                       tmp_path, progress=False)
    finally:
        srv.stop()
    first, second = res["episodes"]
    assert first["stop_reason"].startswith("policy_error: TimeoutError")
    assert second["stop_reason"] == "stop_rule"  # reconnected; the zero policy stops after 3 chunks


def test_cli_replays_recorded_initial_configs(tmp_path):
    from uniwam_sim.cli import main

    assert main(["eval", "--policy", "zero", "--episodes", "2", "--seed", "3", "--videos", "0", "--quiet",
                 "--out", str(tmp_path / "a")]) == 0
    assert main(["eval", "--policy", "expert", "--episodes", "2", "--seed", "77", "--videos", "0", "--quiet",
                 "--replay", str(tmp_path / "a"), "--out", str(tmp_path / "b")]) == 0
    import json

    a = json.loads((tmp_path / "a" / "results.json").read_text())["episodes"]
    b = json.loads((tmp_path / "b" / "results.json").read_text())["episodes"]
    assert [e["initial_config"] for e in a] == [e["initial_config"] for e in b]
    assert main(["eval", "--policy", "zero", "--episodes", "5", "--replay", str(tmp_path / "a"),
                 "--out", str(tmp_path / "c")]) == 2
