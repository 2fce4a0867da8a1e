"""Issue 10: the server against an outside tester, on a real `lidarbench serve` with a real SQLite file (and
PostgreSQL for the daily limit): absurd values, the daily limit under concurrency, hidden ground truth in
messages and summaries, text fields, credentials, job privacy, protocol conformance and slow clients."""

from __future__ import annotations

import json
import re
import socket
import sqlite3
import threading
import time
from datetime import datetime

import httpx
import numpy as np
import pytest
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.server.scoring import load_ground_truth
from lidarbench.server.seed import DEMO_RUNS, DemoRun, demo_trajectory
from test_server_support import LiveServer, upload, variant, wait_job

HIDDEN = "Indoor07"
LIMIT = 20
ENV = {"LIDARBENCH_DAILY_LIMIT": str(LIMIT), "LIDARBENCH_ADMIN_DAILY_LIMIT": "3", "LIDARBENCH_AUTH_FAILURES": "5",
       "LIDARBENCH_AUTH_WINDOW_S": "4", "LIDARBENCH_HEADER_TIMEOUT_S": "2", "LIDARBENCH_BODY_TIMEOUT_S": "2"}
RFC3339 = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?(Z|[+-]\d\d:\d\d)$")


@pytest.fixture(scope="module")
def manifest():
    return load_manifest()


@pytest.fixture(scope="module")
def indoor06(manifest) -> str:
    return demo_trajectory(manifest, DEMO_RUNS[0])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("hardening") / "data", env=ENV).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def tokens(server):
    return {name: server.add_user(name, admin=name == "admin") for name in ("alice", "bob", "crowd", "admin")}


def db(server) -> sqlite3.Connection:
    return sqlite3.connect(server.data / "lidarbench.db")


def client_from(server, address: str, token: str | None = None) -> httpx.Client:
    """A client whose connections come from another loopback address (another client for the server)."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=server.url, headers=headers, timeout=30,
                        transport=httpx.HTTPTransport(local_address=address))


def snapshot(server) -> list[tuple]:
    with db(server) as con:
        return con.execute("SELECT id, method, platform, raw_sha256, ape_mean, deleted_at FROM submissions "
                           "ORDER BY id").fetchall()


# 1. absurd magnitudes, and pages that survive what was stored before the check


def test_an_absurd_position_is_a_422_naming_the_line(server, tokens, indoor06):
    lines = indoor06.splitlines()
    row = next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 3
    parts = lines[row].split()
    lines[row] = " ".join([parts[0], "1e300", *parts[2:]])
    with server.client(tokens["alice"]) as c:
        r = upload(c, "\n".join(lines) + "\n", "huge.tum")
    assert r.status_code == 422, r.text
    bad = [e for e in r.json()["errors"] if e.get("line") == row + 1]
    assert bad and "1e+300" in bad[0]["message"] and bad[0]["text"].split()[1] == "1e300"


def test_a_stored_diverged_run_with_nulls_and_huge_values_still_renders(server, tokens, indoor06):
    """A row as the server stored it before the magnitude check: diverged, null per-pose errors, NaN
    statistics, a 1e300 position. Its pages and API answers must work."""
    with server.client(tokens["alice"]) as c:
        sid = upload(c, variant(indoor06, 300), method="OldDiverged").json()["id"]
    with db(server) as con:
        score = json.loads(con.execute("SELECT score_json FROM submissions WHERE id=?", (sid,)).fetchone()[0])
        score["errors"] = [None] * len(score["errors"])
        score["est_positions"][3] = [1e300, 0.0, 0.0]
        score["rmse"] = score["mean"] = float("nan")
        con.execute("UPDATE submissions SET score_json=?, diverged=1, ape_mean=NULL, ape_std=NULL, ape_rmse=NULL, "
                    "diverged_reason='APE translation RMSE inf m > 5 m' WHERE id=?", (json.dumps(score), sid))
    with server.client() as c:
        page = c.get(f"/submissions/{sid}")
        assert page.status_code == 200 and "OldDiverged" in page.text
        assert c.get(f"/api/submissions/{sid}").status_code == 200
        full = c.get(f"/api/submissions/{sid}/score")
        assert full.status_code == 200 and full.json()["rmse"] is None  # NaN is sent as null, valid JSON
        assert c.get("/leaderboard?sequence=Indoor06").status_code == 200


# 2. the daily limit holds under concurrency (SQLite here, PostgreSQL below); admins have one too


def concurrent_uploads(server, token: str, text: str, n: int) -> list[httpx.Response]:
    barrier = threading.Barrier(n)
    out: list[httpx.Response] = [None] * n  # type: ignore[list-item]

    def one(i: int) -> None:
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=300) as c:
            barrier.wait()
            out[i] = upload(c, variant(text, 100 + i), f"run{i}.tum", method=f"Burst{i}")  # not duplicates

    threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    return out


def check_exactly_the_limit(responses: list[httpx.Response]) -> None:
    codes = sorted(r.status_code for r in responses)
    odd = [r.text[:300] for r in responses if r.status_code not in (201, 429)]
    assert codes.count(201) == LIMIT and codes.count(429) == len(responses) - LIMIT, (codes, odd)
    refused = next(r for r in responses if r.status_code == 429)
    assert int(refused.headers["Retry-After"]) > 0 and "daily submission limit" in refused.json()["detail"]


def test_thirty_concurrent_uploads_against_a_limit_of_twenty_on_sqlite(server, tokens, indoor06):
    responses = concurrent_uploads(server, tokens["crowd"], indoor06, 30)
    check_exactly_the_limit(responses)
    with db(server) as con:
        user = con.execute("SELECT id FROM users WHERE name='crowd'").fetchone()[0]
        assert con.execute("SELECT count(*) FROM submissions WHERE user_id=?", (user,)).fetchone()[0] == LIMIT
        assert con.execute("SELECT count(*) FROM upload_reservations").fetchone()[0] == 0
    with server.client(tokens["crowd"]) as c:
        assert c.get("/api/users/me").json()["submissions_today"] == LIMIT


def test_admins_have_a_daily_limit_too(server, tokens, indoor06):
    with server.client(tokens["admin"]) as c:
        codes = [upload(c, variant(indoor06, 200 + i), method=f"Admin{i}").status_code for i in range(4)]
        assert c.get("/api/users/me").json()["daily_limit"] == 3
    assert codes == [201, 201, 201, 429]


# 3. hidden ground truth: no pose count or span in messages, only the leaderboard's figures


def test_hidden_sequence_rejections_and_summaries_reveal_nothing_of_the_truth(server, tokens, manifest):
    _, gt = load_ground_truth(manifest, HIDDEN)
    text = demo_trajectory(manifest, DemoRun(HIDDEN, "Hidden", "OS0", 0.01, 0.001, 0.01, 0, 1, 1, 10))
    shifted = "\n".join(" ".join([f"{float(ln.split()[0]) + 5000:.6f}", *ln.split()[1:]])
                        for ln in text.splitlines() if not ln.startswith("#"))
    truth = {f"{len(gt)} poses", f"{gt.stamps[0]:.6f}", f"{gt.stamps[-1]:.6f}", f"{gt.stamps[0]:.1f}"}
    with server.client(tokens["admin"]) as admin, server.client(tokens["bob"]) as bob:
        visible = upload(bob, shifted, "late.tum", sequence=HIDDEN)
        assert visible.status_code == 422 and f"{gt.stamps[0]:.6f}" in visible.text  # not hidden yet: said
        assert admin.patch(f"/api/sequences/{HIDDEN}", json={"hidden_ground_truth": True}).status_code == 200
        try:
            late = upload(bob, shifted, "late.tum", sequence=HIDDEN)
            sub = upload(bob, text, "ok.tum", sequence=HIDDEN, method="HiddenSLAM").json()
            seen = {"api": bob.get(f"/api/submissions/{sub['id']}").json(),
                    "mine": next(s for s in bob.get("/api/submissions").json() if s["id"] == sub["id"]),
                    "anonymous": httpx.get(f"{server.url}/api/submissions/{sub['id']}").json()}
            page = bob.get(f"/submissions/{sub['id']}").text
            full = admin.get(f"/api/submissions/{sub['id']}").json()
        finally:
            admin.patch(f"/api/sequences/{HIDDEN}", json={"hidden_ground_truth": False})
    assert late.status_code == 422 and "match" in late.json()["detail"]
    assert not [t for t in truth if t in late.text], late.text
    for who, out in [("upload", sub), *seen.items()]:
        assert out["matched"] is None and out["gt_file"] is None, who
        assert out["ape_mean"] == full["ape_mean"] and out["coverage"] == full["coverage"], who
        assert not [w for w in out["warnings"] if "matched" in w], who
    assert full["matched"] > 0 and full["gt_file"]  # the admin sees everything
    assert "median" not in page and "matched poses" not in page and sub["gt_file"] is None


# 4. text fields with control characters, zero quaternions, and no CLI flags in web messages


@pytest.mark.parametrize("bad", ["Nul\x00Method", "Ansi\x1b[31mRed", "Two\r\nLines", "Bidi\u202eSpoof"])
def test_control_characters_in_text_fields_are_refused_naming_the_field(server, tokens, indoor06, bad):
    before = snapshot(server)
    with server.client(tokens["bob"]) as c:
        r = upload(c, indoor06, method=bad)
        assert r.status_code == 422 and [e["field"] for e in r.json()["errors"]] == ["method"], r.text
        r = upload(c, indoor06, method="Fine", platform=bad)
        assert r.status_code == 422 and [e["field"] for e in r.json()["errors"]] == ["platform"], r.text
        r = c.post("/submit", data={"sequence": "Indoor06", "method": bad, "sensor": "OS0", "frame": "sensor"},
                   files={"file": ("a.tum", indoor06.encode(), "text/plain")})
        assert r.status_code == 422 and ("control character" in r.text or "bidirectional" in r.text)
    with server.client(tokens["alice"]) as alice:
        own = alice.get("/api/submissions").json()[0]["id"]
        patched = alice.patch(f"/api/submissions/{own}", json={"method": bad, "platform": "x"})
        assert patched.status_code == 422 and patched.json()["errors"][0]["field"] == "method", patched.text
        assert alice.post(f"/submissions/{own}/edit", data={"method": bad},
                          headers={"Accept": "text/html"}).status_code == 422
    assert snapshot(server) == before  # nothing stored, nothing changed


def test_zero_quaternions_are_a_422_naming_the_line(server, tokens, indoor06):
    lines = indoor06.splitlines()
    row = next(i for i, ln in enumerate(lines) if not ln.startswith("#")) + 10
    lines[row] = " ".join(lines[row].split()[:4] + ["0", "0", "0", "0"])
    with server.client(tokens["bob"]) as c:
        r = upload(c, "\n".join(lines) + "\n", "zeroq.tum")
    assert r.status_code == 422, r.text
    assert any(e.get("line") == row + 1 and "quaternion" in e["message"] for e in r.json()["errors"]), r.text


def test_web_messages_name_no_command_line_flags(server, tokens, manifest):
    _, gt = load_ground_truth(manifest, "Indoor06")
    stamps = gt.stamps[::50]
    line = "\n".join(f"{t:.6f} {i * 0.1:.3f} 0 0 0 0 0 1" for i, t in enumerate(stamps))  # collinear: degenerate
    with server.client(tokens["bob"]) as c:
        r = upload(c, line + "\n", "line.tum", frame="base_link")
    assert r.status_code == 422 and "degenerate" in r.text and "--" not in r.json()["detail"], r.text


# 5. credentials: sessions, Secure, Origin checks, 429 after repeated failures, no token in pages


def test_login_cookie_is_a_server_side_session_not_the_token(server, tokens):
    token = tokens["alice"]
    with httpx.Client(base_url=server.url) as c:
        r = c.post("/login", data={"token": token, "next": "/my"})
        assert r.status_code == 303
        cookie = r.cookies["lidarbench_session"]
        raw = r.headers["set-cookie"].lower()
        assert token not in r.headers["set-cookie"] and cookie != token
        assert "httponly" in raw and "samesite=lax" in raw and "secure" not in raw and "max-age=" in raw
        assert c.get("/api/users/me").json()["name"] == "alice"
        with db(server) as con:
            stored = [row[0] for row in con.execute("SELECT id_hash FROM login_sessions")]
        assert cookie not in stored and len(stored) >= 1
        r = c.post("/logout", headers={"Origin": server.url})
        assert r.status_code == 303
        c.cookies.set("lidarbench_session", cookie)  # a copy of the cookie kept after logout is worthless
        assert c.get("/api/users/me").status_code == 401


def test_the_cookie_is_secure_behind_https(server, tokens):
    # uvicorn takes the scheme from X-Forwarded-Proto of a proxy on 127.0.0.1 (its forwarded_allow_ips default)
    with httpx.Client(base_url=server.url) as c:
        r = c.post("/login", data={"token": tokens["bob"]}, headers={"X-Forwarded-Proto": "https"})
    assert r.status_code == 303 and "secure" in r.headers["set-cookie"].lower()


def test_cookie_authenticated_changes_need_this_servers_origin(server, tokens, indoor06):
    with server.client(tokens["alice"]) as alice:
        sid = upload(alice, variant(indoor06, 400), method="OriginTest").json()["id"]
    viewer = server.url.rsplit(":", 1)[0] + ":8080"  # the viewer: same host, another port (same-site)
    with httpx.Client(base_url=server.url) as c:
        assert c.post("/login", data={"token": tokens["alice"]}).status_code == 303
        for headers in ({"Origin": viewer}, {"Origin": "http://evil.example"}, {"Referer": viewer + "/x"}, {}):
            r = c.patch(f"/api/submissions/{sid}", json={"method": "Hijacked"}, headers=headers)
            assert r.status_code == 403 and "Origin" in r.json()["detail"], (headers, r.text)
            assert c.post(f"/submissions/{sid}/delete", headers=headers).status_code == 403
        assert c.get(f"/api/submissions/{sid}").json()["method"] == "OriginTest"
        r = c.patch(f"/api/submissions/{sid}", json={"method": "OwnPage"}, headers={"Origin": server.url})
        assert r.status_code == 200 and r.json()["method"] == "OwnPage"
        assert c.post("/login", data={"token": tokens["bob"]}, headers={"Origin": viewer}).status_code == 403


def test_the_submit_form_never_writes_a_pasted_token_back(server, tokens):
    token = tokens["bob"]
    with httpx.Client(base_url=server.url) as c:
        r = c.post("/submit", data={"token": token, "sequence": "Indoor06", "method": "", "sensor": "OS0"},
                   files={"file": ("a.tum", b"1 0 0 0 0 0 0 1\n", "text/plain")})
    assert r.status_code == 422 and token not in r.text


def test_bursts_of_bad_tokens_get_429_per_client(server, tokens):
    with client_from(server, "127.0.0.3", "lb_guess") as guesser, client_from(server, "127.0.0.4",
                                                                               tokens["bob"]) as other:
        codes = [guesser.get("/api/users/me").status_code for _ in range(8)]
        blocked = guesser.get("/api/users/me")
        assert other.get("/api/users/me").status_code == 200  # another client is not affected
    assert codes[:5] == [401] * 5 and set(codes[5:]) == {429}, codes
    assert blocked.status_code == 429 and 1 <= int(blocked.headers["Retry-After"]) <= 4
    with client_from(server, "127.0.0.3", tokens["bob"]) as same:  # the right token from the guesser: still 429
        assert same.get("/api/users/me").status_code == 429
        time.sleep(int(blocked.headers["Retry-After"]) + 0.5)
        assert same.get("/api/users/me").status_code == 200  # the window has passed


def test_bursts_of_wrong_logins_get_429_per_client_and_per_account(server, tokens):
    with client_from(server, "127.0.0.5") as c:
        codes = [c.post("/login", data={"token": f"lb_wrong{i}"}).status_code for i in range(7)]
        r = c.post("/login", data={"token": "lb_wrong"})
    assert codes[:5] == [401] * 5 and set(codes[5:]) == {429} and "Retry-After" in r.headers, codes
    for i in range(5):  # five clients, one wrong login each, all naming alice
        with client_from(server, f"127.0.1.{i + 1}") as c:
            assert c.post("/login", data={"name": "alice", "token": "lb_nope"}).status_code == 401
    with client_from(server, "127.0.2.1") as c:
        assert c.post("/login", data={"name": "alice", "token": tokens["alice"]}).status_code == 429
        assert c.post("/login", data={"name": "bob", "token": tokens["bob"]}).status_code == 303
    with client_from(server, "127.0.2.2", tokens["alice"]) as api:  # the account's API token still works
        assert api.get("/api/users/me").status_code == 200


# 6. jobs: a normal user reads only their own, without server paths, PIDs or logs


def test_a_normal_user_cannot_read_another_users_job(server, tokens):
    with server.client(tokens["admin"]) as admin:
        sid = admin.get("/api/submissions?all=true").json()[0]["id"]
        job = admin.post("/api/jobs", json={"kind": "score", "params": {"submission_id": sid}}).json()
        assert wait_job(admin, job["id"], ("succeeded",))["artifacts_dir"]
    with db(server) as con:  # a job of bob's (users cannot start jobs yet; the baselines will)
        bob_id = con.execute("SELECT id FROM users WHERE name='bob'").fetchone()[0]
        con.execute("INSERT INTO jobs (kind, sequence, params_json, status, progress, log_tail, user_id, "
                    "cancel_requested, pid, artifacts_dir, error, created_at) VALUES ('score', 'Indoor06', '{}', "
                    "'failed', 1.0, '/srv/secret/path log', ?, 0, 4242, '/srv/secret/jobs/9', "
                    "'Traceback at /srv/secret/x.py', '2026-12-15 00:00:00')", (bob_id,))
    with server.client(tokens["bob"]) as bob, server.client(tokens["alice"]) as alice:
        mine = bob.get("/api/jobs").json()
        assert bob.get(f"/api/jobs/{job['id']}").status_code == 404
        assert alice.get("/api/jobs").json() == []
        jobs_page = alice.get("/jobs").text
    assert [j["kind"] for j in mine] == ["score"] and mine[0]["id"] != job["id"]
    text = json.dumps(mine)
    assert "/srv/secret" not in text and "4242" not in text and mine[0]["pid"] is None
    assert f"/api/jobs/{job['id']}" not in jobs_page and "/srv/secret" not in jobs_page


# 7. protocol conformance


def test_timestamps_are_rfc3339_with_an_offset(server, tokens):
    with server.client(tokens["admin"]) as c:
        sub = c.get("/api/submissions?all=true").json()[0]
        job = c.get("/api/jobs").json()[0]
    for value in (sub["created_at"], job["created_at"]):
        assert RFC3339.match(value), value
        assert datetime.fromisoformat(value.replace("Z", "+00:00")).utcoffset().total_seconds() == 0


def test_the_openapi_document_describes_what_is_sent(server, tokens):
    with server.client(tokens["alice"]) as c:
        spec = c.get("/openapi.json").json()
        bad = c.get("/api/submissions/not-a-number")
        head, get = c.head("/api/sequences"), c.get("/api/sequences")
        strict = c.patch("/api/sequences/Indoor06", json={"hidden_ground_truth": 0})
    assert "HTTPValidationError" not in json.dumps(spec)
    op = spec["paths"]["/api/submissions/{submission_id}"]["get"]
    assert op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorOut")
    assert set(bad.json()) == {"detail", "errors"} and bad.status_code == 422
    assert {"401", "403", "404", "409", "429"} <= set(spec["paths"]["/api/jobs"]["post"]["responses"])
    assert "head" in spec["paths"]["/api/sequences"]
    assert head.status_code == 200 and head.content == b"" and head.headers["content-length"] == str(len(get.content))
    assert strict.status_code in (403, 422)  # alice is no admin: 403 before the body is even read
    with server.client(tokens["admin"]) as admin:
        r = admin.patch("/api/sequences/Indoor06", json={"hidden_ground_truth": 0})
        assert r.status_code == 422 and "boolean" in r.text
        assert admin.get("/api/sequences/Indoor06").json()["hidden_ground_truth"] is False


# 8. slow clients are cut off


def test_half_sent_requests_are_cut_off(server):
    socks = []
    for i in range(100):
        s = socket.create_connection(("127.0.0.1", server.port))
        s.sendall(b"GET /api/sequences HTTP/1.1\r\nHost: x\r\nX-Slow: " + str(i).encode())  # headers never end
        socks.append(s)
    body = socket.create_connection(("127.0.0.1", server.port))
    body.sendall(b"POST /login HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-www-form-urlencoded\r\n"
                 b"Content-Length: 1000\r\n\r\ntoken=lb_")  # a body that stops
    socks.append(body)
    started = time.monotonic()
    closed = 0
    for s in socks:
        s.settimeout(15)
        try:
            closed += s.recv(1024) == b""
        except (ConnectionResetError, TimeoutError):
            closed += 0
        s.close()
    assert closed == len(socks) and time.monotonic() - started < 10
    with server.client() as c:  # and the server still answers
        assert c.get("/api/sequences").status_code == 200


def test_nothing_stored_was_lost_and_the_log_has_no_tracebacks(server):
    rows = snapshot(server)
    assert len(rows) >= LIMIT + 3 and all(r[3] for r in rows)
    assert "Traceback" not in server.log()
    assert np.isfinite([r[4] for r in rows if r[4] is not None]).all()


@pytest.mark.postgres
@pytest.mark.slow
def test_thirty_concurrent_uploads_against_a_limit_of_twenty_on_postgresql(tmp_path, postgres_url, indoor06):
    srv = LiveServer(tmp_path / "pg", db_url=postgres_url, env=ENV).start()
    try:
        token = srv.add_user("pgcrowd")
        check_exactly_the_limit(concurrent_uploads(srv, token, indoor06, 30))
        with srv.client(token) as c:
            assert c.get("/api/users/me").json()["submissions_today"] == LIMIT
            assert len(c.get("/api/submissions").json()) == LIMIT
    finally:
        srv.stop()
    assert "Traceback" not in srv.log()
