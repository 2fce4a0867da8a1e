"""A hidden-ground-truth sequence is scored on the server, and no route ever serves its ground truth or its
per-pose errors: every route of the app is requested (as anonymous, owner and admin) and searched for them."""

from __future__ import annotations

import re

import numpy as np
import pytest
from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape
from lidarbench.pipeline.manifest import load_manifest
from lidarbench.pipeline.trajectory import parse_trajectory
from lidarbench.server.app import create_app
from lidarbench.server.scoring import load_ground_truth
from lidarbench.server.seed import DemoRun, demo_trajectory
from lidarbench.server.settings import Settings
from starlette.routing import Mount
from test_server_support import LiveServer, upload, wait_job

HIDDEN, VISIBLE = "Indoor07", "Indoor06"


def markers(manifest, sequence: str, text: str) -> set[str]:
    """Strings that only a response leaking this sequence's ground truth or per-pose errors would contain."""
    _, gt = load_ground_truth(manifest, sequence)
    est = parse_trajectory(text.encode(), "est.tum").trajectory
    result = evaluate_ape(gt, est, ApeConfig(align="se3", extrinsic=manifest.extrinsic("OS0").matrix()))
    values = list(gt.positions[np.linspace(0, len(gt) - 1, 40).astype(int)].ravel())
    values += list(result.errors[np.linspace(0, len(result.errors) - 1, 40).astype(int)])
    found = {f"{v:.6f}" for v in values if abs(v) > 0.01} | {repr(float(v)) for v in values if abs(v) > 0.01}
    return {m for m in found if len(m.lstrip("-")) >= 8}


def flat_routes(routes):
    """app.routes with included routers expanded (FastAPI keeps them as one entry per include)."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from flat_routes(inner.routes)
        else:
            yield route


def all_requests(app, sequence: str, submission_id: int, job_id: int) -> list[tuple[str, str]]:
    ids = {"name": sequence, "submission_id": str(submission_id), "job_id": str(job_id), "action": "rerun",
           "kind": "json", "path": "nope.bag"}
    out = []
    for route in flat_routes(app.routes):
        if isinstance(route, Mount):
            out.append(("GET", route.path + "/style.css"))
            continue
        path = re.sub(r"\{(\w+)(:\w+)?\}", lambda m: ids[m.group(1)], route.path)
        for method in sorted(getattr(route, "methods", None) or {"GET"}):
            if method == "HEAD":
                continue
            out.append((method, path))
            if method == "GET":
                out.append((method, f"{path}?sequence={sequence}"))
    return out


def walk(server, app, tokens, sequence, submission_id, job_id):
    """(method, path, who, status, body) for every route, with the owner's, the admin's and no token."""
    seen = []
    for who, token in (("anonymous", None), ("owner", tokens["owner"]), ("admin", tokens["admin"])):
        with server.client(token) as c:
            for method, path in all_requests(app, sequence, submission_id, job_id):
                if method == "DELETE":  # the API delete would end the walk early; the page's delete is walked
                    continue
                r = c.request(method, path, headers={"Accept": "text/html,application/json"})
                assert r.status_code < 500, (method, path, r.status_code, r.text[:300])
                seen.append((method, path, who, r.status_code, r.text))
    return seen


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    manifest = load_manifest()
    server = LiveServer(tmp_path_factory.mktemp("hidden") / "data", env={"LIDARBENCH_DAILY_LIMIT": "0"}).start()
    tokens = {"owner": server.add_user("owner"), "admin": server.add_user("boss", admin=True)}
    texts = {seq: demo_trajectory(manifest, DemoRun(seq, "HideTest", "OS0", 0.01, 0.001, 0.01, 0.003, 1, 1, 10))
             for seq in (HIDDEN, VISIBLE)}
    with server.client(tokens["admin"]) as admin, server.client(tokens["owner"]) as owner:
        assert owner.patch(f"/api/sequences/{HIDDEN}", json={"hidden_ground_truth": True}).status_code == 403
        r = admin.patch(f"/api/sequences/{HIDDEN}", json={"hidden_ground_truth": True})
        assert r.status_code == 200 and r.json()["hidden_ground_truth"]
        subs = {seq: upload(owner, texts[seq], sequence=seq, method="HideTest").json() for seq in texts}
        jobs = {}
        for seq in texts:
            job = admin.post("/api/jobs", json={"kind": "score", "params": {"submission_id": subs[seq]["id"]}})
            jobs[seq] = wait_job(admin, job.json()["id"], ("succeeded",))
    yield manifest, server, tokens, texts, subs, jobs
    server.stop()


def test_hidden_sequence_is_still_scored_and_ranked(setup):
    _, server, _, _, subs, _ = setup
    sub = subs[HIDDEN]
    assert sub["ape_mean"] is not None and 0 < sub["ape_mean"] < 0.5
    with server.client() as c:
        board = c.get(f"/api/leaderboard?sequence={HIDDEN}").json()
        assert c.get(f"/api/sequences/{HIDDEN}/groundtruth").status_code == 403
        assert c.get(f"/api/submissions/{sub['id']}/score").status_code == 403
        page = c.get(f"/submissions/{sub['id']}").text
    assert sub["id"] in [r["submission_id"] for r in board["rows"]]
    assert "hidden" in page and "<svg" not in page


def test_no_route_serves_hidden_ground_truth_or_per_pose_errors(setup):
    manifest, server, tokens, texts, subs, jobs = setup
    app = create_app(Settings(data_dir=server.data))
    secret = markers(manifest, HIDDEN, texts[HIDDEN])
    assert len(secret) > 100
    seen = walk(server, app, tokens, HIDDEN, subs[HIDDEN]["id"], jobs[HIDDEN]["id"])
    routes = list(flat_routes(app.routes))
    paths = {p.split("?")[0] for _, p, *_ in seen}
    assert len(routes) > 25 and len(paths) >= len({getattr(r, "path", "") for r in routes}) - 1
    for method, path, who, status, body in seen:
        leaked = [m for m in secret if m in body]
        assert not leaked, f"{method} {path} as {who} ({status}) contains ground truth values {leaked[:5]}"
        assert 'class="gt"' not in body, f"{method} {path} as {who} draws the ground-truth path"
    deleted = [status for m, p, who, status, _ in seen if p == f"/submissions/{subs[HIDDEN]['id']}/delete"]
    assert 303 in deleted  # the owner's pass walked the delete form too (last: pages come after the API)


def test_the_same_walk_finds_the_ground_truth_of_a_visible_sequence(setup):
    """The check above can fail: for a sequence that is not hidden the same markers are found."""
    manifest, server, tokens, texts, subs, jobs = setup
    app = create_app(Settings(data_dir=server.data))
    public = markers(manifest, VISIBLE, texts[VISIBLE])
    seen = walk(server, app, tokens, VISIBLE, subs[VISIBLE]["id"], jobs[VISIBLE]["id"])
    leaking = {(m, p) for m, p, _, _, body in seen if any(x in body for x in public)}
    assert ("GET", f"/api/sequences/{VISIBLE}/groundtruth") in leaking
    assert ("GET", f"/api/submissions/{subs[VISIBLE]['id']}/score") in leaking
    assert any('class="gt"' in body for m, p, *_, body in seen if p == f"/submissions/{subs[VISIBLE]['id']}")
