"""The scorer service over real HTTP on 127.0.0.1: valid, invalid and oversized requests."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import httpx
import numpy as np
import pytest
from scoring_fixtures import subprocess_env

from scoring import Rules, TermWeights, score_windows
from scoring.service import background_server

MAX_BODY = 200_000


@pytest.fixture(scope="module")
def url():
    with background_server(max_body_bytes=MAX_BODY) as base:
        yield base


@pytest.fixture(scope="module")
def client(url):
    with httpx.Client(base_url=url, timeout=10.0) as c:
        yield c


def window(speed=5.0, throttle=0.2, gap=None, lane_offset=0.0, n=10):
    def values(v):
        return list(v) if isinstance(v, (list, tuple)) else [v] * n
    return {"speed": values(speed), "throttle": values(throttle), "gap": values(gap),
            "lane_offset": values(lane_offset)}


def as_arrays(w):
    gap = [np.inf if g is None else g for g in w["gap"]]
    return [np.array([w[k]], dtype=float) for k in ("speed", "throttle")] + [np.array([gap]),
                                                                            np.array([w["lane_offset"]], dtype=float)]


def test_health_rules_and_openapi(client):
    assert client.get("/health").json()["status"] == "ok"
    assert client.get("/rules").json() == Rules.default().to_dict()
    schema = client.get("/openapi.json").json()
    assert {"/score", "/compare", "/rules", "/health"} <= set(schema["paths"])
    components = schema["components"]["schemas"]
    assert {"Window", "ScoreRequest", "CompareRequest", "CompareResponse"} <= set(components)
    body = schema["paths"]["/compare"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert body == {"$ref": "#/components/schemas/CompareRequest"}
    assert components["Window"]["properties"]["gap"]["items"]["anyOf"][1] == {"type": "null"}


def test_score_matches_the_library_and_null_gap_is_inf(client):
    windows = [window(), window(speed=12.0, throttle=0.9, gap=[8.0, None, 6.0] + [7.0] * 7, lane_offset=-0.4),
               window(gap=[19.99] + [None] * 11, n=12)]
    response = client.post("/score", json={"windows": windows})
    assert response.status_code == 200, response.text
    body = response.json()
    for w, got, terms in zip(windows, body["scores"], body["terms"]):
        expected, expected_terms = score_windows(*as_arrays(w))
        assert got == pytest.approx(expected[0])
        assert terms == pytest.approx({k: v[0] for k, v in expected_terms.items()})
    assert body["terms"][1]["gap_term"] == pytest.approx(1 / np.mean([8, 6] + [7] * 7))
    assert body["terms"][0]["gap_term"] == 0.0


def test_compare_labels_pairs(client):
    calm, wild = window(speed=3.0), window(speed=15.0, throttle=0.9, gap=[5.0] * 10, lane_offset=1.0)
    response = client.post("/compare", json={"pairs": [{"a": wild, "b": calm}, {"a": calm, "b": wild},
                                                       {"a": calm, "b": window(speed=3.1)}]})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["labels"] == [1.0, 0.0, 0.5]
    sa, _ = score_windows(*as_arrays(wild))
    assert body["scores_a"][0] == pytest.approx(sa[0])


@pytest.mark.parametrize(
    "payload, words",
    [
        ({"windows": [window(n=9)]}, "window_steps=10"),
        ({"windows": [{**window(), "speed": [1.0] * 11}]}, "differ in length"),
        ({"windows": [window(speed=-1.0)]}, "'speed' is negative"),
        ({"windows": [window(throttle=1.5)]}, "outside [0, 1]"),
        ({"windows": [window(gap=-3.0)]}, "'gap' is negative"),
        ({"pairs": [{"a": window(), "b": window(n=5)}]}, "pairs[].b[0]"),
    ],
)
def test_invalid_windows_get_422_with_a_message(client, payload, words):
    path = "/compare" if "pairs" in payload else "/score"
    response = client.post(path, json=payload)
    assert response.status_code == 422
    assert words in response.json()["detail"]


@pytest.mark.parametrize(
    "content",
    [b"{not json", b'{"windows": [{"speed": "fast"}]}', b'{"windows": 3}', b'{"window": []}',
     json.dumps({"windows": [{**window(), "extra": [1]}]}).encode()],
)
def test_malformed_requests_get_4xx_json_and_the_server_keeps_serving(client, content):
    response = client.post("/score", content=content, headers={"content-type": "application/json"})
    assert response.status_code in (400, 422)
    assert "detail" in response.json()
    assert client.post("/score", json={"windows": [window()]}).status_code == 200


def test_oversized_bodies_get_413_by_content_length_and_by_counting(url, client):
    big = json.dumps({"windows": [window()] * 2000}).encode()
    assert len(big) > MAX_BODY
    for _ in range(3):  # on one keep-alive connection: the 413 must arrive every time
        response = client.post("/score", content=big, headers={"content-type": "application/json"})
        assert response.status_code == 413 and "larger than" in response.json()["detail"]

    def chunks():  # no Content-Length: the server must count
        for i in range(0, len(big), 16_384):
            yield big[i:i + 16_384]

    with httpx.Client(base_url=url, timeout=10.0) as fresh:
        response = fresh.post("/score", content=chunks(), headers={"content-type": "application/json"})
    assert response.status_code == 413
    assert client.get("/health").status_code == 200
    assert client.post("/score", json={"windows": [window()] * 50}).status_code == 200


def test_service_uses_its_rules():
    rules = Rules(weights=TermWeights(speed=0.0, throttle=0.0, gap=0.0, lane=0.0))
    with background_server(rules=rules) as base, httpx.Client(base_url=base, timeout=10.0) as c:
        assert c.post("/score", json={"windows": [window(speed=20.0)]}).json()["scores"] == [0.0]
        assert c.get("/rules").json()["weights"]["speed"] == 0.0


def test_serve_command_listens_on_loopback(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rules = tmp_path / "r.yaml"
    rules.write_text("tie_margin: 0.2\n")
    proc = subprocess.Popen([sys.executable, "-m", "scoring", "serve", "--port", str(port), "--rules", str(rules)],
                            env=subprocess_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                response = httpx.get(f"http://127.0.0.1:{port}/rules", timeout=1.0)
                break
            except httpx.TransportError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"serve did not come up: {proc.communicate()[1]}") from None
                time.sleep(0.1)
        assert response.json()["tie_margin"] == 0.2
    finally:
        proc.terminate()
        proc.communicate(timeout=10)  # also closes the pipe


def test_serve_refuses_bad_rules_before_listening(tmp_path, capsys):
    from scoring.cli import main

    (tmp_path / "r.yaml").write_text("weights: {gap: -2}\n")
    assert main(["serve", "--rules", str(tmp_path / "r.yaml")]) == 2
    assert "weights.gap" in capsys.readouterr().err


def test_labels_over_http_follow_the_tie_margin_rule(client):
    rng = np.random.default_rng(0)
    pairs = []
    for _ in range(64):
        pairs.append({side: window(speed=float(rng.uniform(0, 15)), throttle=float(rng.uniform(0, 1)),
                                   gap=float(rng.uniform(1, 30)), lane_offset=float(rng.normal()))
                      for side in ("a", "b")})
    body = client.post("/compare", json={"pairs": pairs}).json()
    # The documented rule, written out: 1 if a is more aggressive by more than the 0.05 margin, 0 if b is, else a tie.
    margin = Rules.default().tie_margin
    assert margin == 0.05
    expected = [1.0 if a - b > margin else 0.0 if b - a > margin else 0.5
                for a, b in zip(body["scores_a"], body["scores_b"])]
    assert body["labels"] == expected
    assert {0.0, 1.0} <= set(body["labels"])
