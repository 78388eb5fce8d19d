"""`tcat2m serve` over HTTP on 127.0.0.1: every endpoint, every kind of bad request, the
bounded queue, and a load test (the shared tiny run; `slow`)."""

from __future__ import annotations

import http.client
import io
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from urllib.parse import urlsplit

import numpy as np
import pytest

from tcat2m_jax.serve.validation import decode_array


def raw(live, method: str, path: str, headers: dict[str, str], body: bytes = b""):
    """A request exactly as written (no client-side normalisation): (status, JSON or bytes)."""
    u = urlsplit(live.url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
    conn.putrequest(method, path, skip_host="Host" in headers, skip_accept_encoding=True)
    for k, v in headers.items():
        conn.putheader(k, v)
    conn.endheaders()
    if body:
        conn.send(body)
    r = conn.getresponse()
    content = r.read()
    conn.close()
    try:
        return r.status, json.loads(content)
    except ValueError:
        return r.status, content


def test_health_describes_the_run_and_the_queue(live):
    status, doc = live.json("/api/health")
    assert status == 200 and doc["status"] == "ok"
    assert doc["queue"] == {"waiting": 0, "max": 16}
    assert doc["dataset"] == "humanml3d" and doc["joints"] == 22 and len(doc["parents"]) == 22
    assert doc["length"] == {"min": 40, "max": 196, "multiple_of": 4, "estimate": True}
    assert {"bvh", "joints.npy", "features.npy", "gif"} <= set(doc["formats"])
    status, headers, body = live.request("/api/health", method="HEAD")
    assert status == 200 and body == b"" and int(headers["Content-Length"]) > 0


def test_warm_up_compiles_every_default_program_so_no_request_compiles(live):
    from tcat2m_jax import pipeline

    assert [line.split(":")[0] for line in live.warmup_lines] == [
        f"[tcat2m serve] warm-up {i}/{len(live.warmup_lines)}"
        for i in range(1, len(live.warmup_lines) + 1)]
    before = (pipeline._sample._cache_size(), pipeline._estimate._cache_size())
    for length in ("estimate", 40, 68, 100, 132, 164, 196):
        status, doc = live.json("/api/generate", {"prompt": "a person runs", "length": length})
        assert status == 200
    status, doc = live.json("/api/edit", {"prompt": "a person jumps", "start": 50, "end": 90,
                                          "motion": {"id": doc["id"], "sample": 0}})
    assert status == 200  # an edit of a 196-frame motion
    assert (pipeline._sample._cache_size(), pipeline._estimate._cache_size()) == before


def test_generate_returns_what_the_python_api_returns(live):
    body = {"prompt": "a person walks forward", "length": 196, "seed": 11, "guidance_scale": 3}
    status, doc = live.json("/api/generate", body)
    assert status == 200
    assert (doc["seed"], doc["guidance_scale"], doc["fps"], doc["skeleton"]) == (
        11, 3.0, 20.0, "humanml3d")
    (sample,) = doc["samples"]
    assert sample["length"] == 196 and sample["estimated_length"] is False
    joints = decode_array(sample["joints"], "joints")
    features = decode_array(sample["features"], "features")
    expected = live.pipe.generate(["a person walks forward"], [196], seed=11, cond_scale=3.0)
    feats, jts = expected.motion(0)
    np.testing.assert_array_equal(features, feats)  # same program, same seed: bit-exact
    np.testing.assert_array_equal(joints, jts)


def test_cond_scale_is_answered_and_the_old_name_is_answered_as_deprecated(live):
    status, info = live.json("/api/health")
    assert info["cond_scale"] == {"default": live.pipe.config.generation.cond_scale,
                                  "min": 0.0, "max": 20.0}
    assert info["guidance_scale"] == {**info["cond_scale"], "deprecated": "use cond_scale"}
    body = {"prompt": "a person walks forward", "length": 40, "seed": 3}
    status, doc = live.json("/api/generate", {**body, "cond_scale": 2})
    assert status == 200 and doc["cond_scale"] == 2.0
    assert "guidance_scale" not in doc and "deprecated" not in doc
    status, old = live.json("/api/generate", {**body, "guidance_scale": 2})
    assert status == 200 and old["cond_scale"] == old["guidance_scale"] == 2.0
    assert old["deprecated"] == [
        "guidance_scale: renamed cond_scale (the name of the CLI, the Python API and the config); "
        "the old name is accepted until the next release"]
    assert old["samples"][0]["joints"] == doc["samples"][0]["joints"]  # the same request


def test_generate_estimates_lengths_picks_seeds_and_returns_several_samples(live):
    status, doc = live.json("/api/generate", {"prompt": "someone jumps", "num_samples": 3,
                                              "encoding": "lists"})
    assert status == 200 and len(doc["samples"]) == 3
    for s in doc["samples"]:
        assert s["estimated_length"] is True and 40 <= s["length"] <= 196
        assert s["length"] % 4 == 0
        assert np.asarray(s["joints"]).shape == (s["length"], 22, 3)
        assert np.asarray(s["features"]).shape == (s["length"], 263)
    again = live.json("/api/generate", {"prompt": "someone jumps", "num_samples": 3,
                                        "encoding": "lists", "seed": doc["seed"]})[1]
    assert [s["joints"] for s in again["samples"]] == [s["joints"] for s in doc["samples"]]


def test_edit_by_reference_and_by_features_keeps_the_frames_outside_the_range(live):
    status, doc = live.json("/api/generate", {"prompt": "a person walks", "length": 160,
                                              "seed": 2})
    original = decode_array(doc["samples"][0]["features"], "features")
    by_ref = live.json("/api/edit", {"prompt": "a person jumps", "start": 40, "end": 80,
                                     "seed": 5, "motion": {"id": doc["id"], "sample": 0}})[1]
    by_features = live.json("/api/edit", {"prompt": "a person jumps", "start": 40, "end": 80,
                                          "seed": 5, "features": doc["samples"][0]["features"]})
    assert by_features[0] == 200
    a = decode_array(by_ref["samples"][0]["features"], "f")
    b = decode_array(by_features[1]["samples"][0]["features"], "f")
    np.testing.assert_array_equal(a, b)
    assert (by_ref["start"], by_ref["end"], by_ref["samples"][0]["length"]) == (40, 80, 160)
    np.testing.assert_array_equal(a[:40], original[:40])
    np.testing.assert_array_equal(a[80:], original[80:])
    assert not np.array_equal(a[40:80], original[40:80])


# The MP4 writer starts ffmpeg (fork + exec at once), which JAX's fork warning also reports.
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_downloads_are_the_package_formats_of_the_stored_motion(live, tmp_path):
    from tcat2m_jax.export import export_motion
    from tcat2m_jax.export.bone_names import JOINT_NAMES
    from tcat2m_jax.formats.bvh import bvh_forward_kinematics, read_bvh

    doc = live.json("/api/generate", {"prompt": "a person waves", "length": 60, "seed": 3})[1]
    sample = doc["samples"][0]
    joints = decode_array(sample["joints"], "joints")
    features = decode_array(sample["features"], "features")
    files = {}
    for fmt, url in sample["downloads"].items():
        status, headers, content = live.request(url)
        assert status == 200, (fmt, content[:200])
        assert headers["Content-Disposition"] == f'attachment; filename="{doc["id"]}_0.{fmt}"'
        files[fmt] = content
    assert {"bvh", "joints.npy", "features.npy", "gif", "smpl.npz"} <= set(files)
    np.testing.assert_array_equal(np.load(io.BytesIO(files["joints.npy"])), joints)
    np.testing.assert_array_equal(np.load(io.BytesIO(files["features.npy"])), features)
    # The BVH and SMPL files are the ones `Motions.save` writes for this motion (feet cleaned
    # from its contact channels): the BVH byte for byte, the SMPL arrays exactly.
    entry = export_motion(tmp_path / "m", joints=joints, features=features,
                          formats=("bvh", "smpl"), skeleton="humanml3d", fps=doc["fps"],
                          text="a person waves")
    assert files["bvh"] == (tmp_path / "m.bvh").read_bytes()
    with np.load(io.BytesIO(files["smpl.npz"])) as got, np.load(tmp_path / "m_smpl.npz") as want:
        assert sorted(got.files) == sorted(want.files)
        for key in want.files:
            np.testing.assert_array_equal(got[key], want[key])
    bvh = read_bvh(tmp_path / "m.bvh")
    order = [bvh["names"].index(name) for name in JOINT_NAMES["humanml3d"]]  # file -> ours
    fk = bvh_forward_kinematics(bvh)[:, order]
    assert fk.shape == joints.shape
    # One length per bone over the motion (shared by the left and right bone: the symmetric
    # T-pose) and the feet pinned: close to the joints relative to the root, not exact (this
    # test run's bone lengths vary over a motion by centimetres).
    pose_error = np.linalg.norm((fk - fk[:, :1]) - (joints - joints[:, :1]), axis=-1)
    assert float(np.mean(pose_error)) < 0.06
    # Heights kept, up to the move that puts the lowest foot on the floor.
    np.testing.assert_allclose(fk[:, 0, 1], joints[:, 0, 1] + entry["floor_shift_m"], atol=0.05)
    with np.load(io.BytesIO(files["smpl.npz"])) as smpl:
        assert smpl["poses"].shape == (60, 156) and smpl["trans"].shape == (60, 3)
    assert files["gif"][:6] == b"GIF89a"
    if "mp4" in files:
        assert files["mp4"][4:8] == b"ftyp"


@pytest.mark.parametrize("path, status, message", [
    ("/api/motions/0123456789abcdef/0.bvh", 404, "motion 0123456789abcdef: not found"),
    ("/api/motions/{id}/5.bvh", 404, "no sample 5 (it has 1)"),
    ("/api/motions/{id}/0.exe", 404, "format 'exe': expected one of bvh"),
    ("/api/motions/../../etc/passwd", 404, "not found"),
    ("/api/nothing", 404, "/api/nothing: not found (the API is"),
    ("/assets/../pyproject.toml", 404, "not found"),
    ("/assets/%2e%2e/cli.py", 404, "not found"),
    ("/etc/passwd", 404, "/etc/passwd: not found"),
])
def test_unknown_paths_and_motions_are_404(live, path, status, message):
    doc = live.json("/api/generate", {"prompt": "a person waves", "length": 48, "seed": 1})[1]
    got, body = raw(live, "GET", path.format(id=doc["id"]), {"Host": "127.0.0.1"})
    assert got == status and message in body["error"], body


@pytest.mark.parametrize("method, path, headers, body, status, message", [
    ("POST", "/api/generate", {"Content-Type": "application/json"},
     b'{"prompt": "x", "length": 1000}', 400, "length: 1000 frames"),
    ("POST", "/api/generate", {"Content-Type": "application/json"},
     b'{"prompt": "x", "num_samples": 99}', 400, "num_samples: expected an integer in [1, 8]"),
    ("POST", "/api/generate", {"Content-Type": "application/json"},
     json.dumps({"prompt": "y" * 400}).encode(), 400, "prompt: 400 characters"),
    ("POST", "/api/generate", {"Content-Type": "application/json"}, b'["a person"]', 400,
     "body: expected a JSON object, got list"),
    ("POST", "/api/generate", {"Content-Type": "application/json"}, b'{"prompt": ', 400,
     "body: invalid JSON"),
    ("POST", "/api/generate", {"Content-Type": "application/json"},
     b'{"prompt": "x", "out": "/tmp/x.npy"}', 400, "out: unknown field"),
    ("POST", "/api/edit", {"Content-Type": "application/json"},
     b'{"prompt": "x", "start": 0, "end": 10, "motion": {"id": "0123456789abcdef"}}', 404,
     "motion 0123456789abcdef: not found"),
    ("POST", "/api/edit", {"Content-Type": "application/json"},
     b'{"prompt": "x", "start": 0, "end": 10}', 400, "features/motion: expected exactly one"),
    ("POST", "/api/generate", {"Content-Type": "text/plain"}, b'{"prompt": "x"}', 415,
     "Content-Type: expected application/json, got text/plain"),
    ("POST", "/api/generate", {"Content-Type": "application/json"}, b"", 411,
     "Content-Length: required"),
    ("POST", "/api/generate", {"Content-Type": "application/json",
                               "Content-Length": str(10**9)}, b"", 413,
     "body: 1000000000 bytes, at most 16777216"),
    ("GET", "/api/generate", {}, b"", 405, "method GET: expected POST"),
    ("POST", "/api/health", {"Content-Type": "application/json", "Content-Length": "2"}, b"{}",
     405, "method POST: expected GET or HEAD"),
    ("DELETE", "/", {}, b"", 405, "method DELETE: expected GET or HEAD"),
    ("GET", "/api/health", {"Host": "evil.example:80"}, b"", 403,
     "Host: 'evil.example:80' is not a loopback name"),
])
def test_bad_requests_get_4xx_and_a_clear_message(live, method, path, headers, body, status,
                                                 message):
    headers = {"Host": "127.0.0.1", **headers}
    if body and "Content-Length" not in headers:
        headers["Content-Length"] = str(len(body))
    got, doc = raw(live, method, path, headers, body)
    assert got == status and doc["status"] == status and message in doc["error"], doc
    assert live.json("/api/health")[0] == 200


def test_method_not_allowed_names_the_allowed_ones(live):
    status, headers, _ = live.request("/api/generate", method="GET")
    assert status == 405 and headers["Allow"] == "POST"


def test_the_page_and_its_vendored_files_are_served(live):
    status, headers, page = live.request("/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b'"three": "/assets/three.module.min.js"' in page  # import map: nothing from a CDN
    assert b"http" not in page.replace(b"http-equiv", b"")
    for name, kind in (("app.js", "text/javascript"), ("three.module.min.js", "text/javascript"),
                       ("OrbitControls.js", "text/javascript"), ("style.css", "text/css"),
                       ("three.LICENSE.txt", "text/plain")):
        status, headers, content = live.request(f"/assets/{name}")
        assert status == 200 and headers["Content-Type"].startswith(kind) and content, name
    assert b"The MIT License" in live.request("/assets/three.LICENSE.txt")[2]


def test_a_full_queue_answers_503_with_retry_after(live):
    started, release = threading.Event(), threading.Event()
    blocked = [live.app.worker.submit(lambda: (started.set(), release.wait(60)))]
    assert started.wait(60)  # the worker is busy; now nothing leaves the queue
    try:
        while True:  # fill the queue behind the blocked job
            try:
                blocked.append(live.app.worker.submit(lambda: None))
            except Exception:  # noqa: BLE001 - Busy: full
                break
        status, headers, body = live.request("/api/generate", {"prompt": "a person walks"})
        doc = json.loads(body)
        assert status == 503 and headers["Retry-After"] == "1"
        assert doc["error"].startswith("the model is busy: 16 requests are already waiting")
        status, doc = live.json("/api/health")  # health never waits for the model
        assert status == 200 and doc["queue"] == {"waiting": 16, "max": 16}
    finally:
        release.set()
    for f in blocked:
        f.result(timeout=60)
    assert live.json("/api/generate", {"prompt": "a person walks", "length": 40})[0] == 200


def test_an_unexpected_error_is_a_500_with_its_message_and_the_server_goes_on(live,
                                                                           monkeypatch):
    def broken(req, seed):
        raise RuntimeError("the model fell over")

    monkeypatch.setattr(live.app.service, "generate", broken)
    status, doc = live.json("/api/generate", {"prompt": "a person walks"})
    assert status == 500 and doc["error"] == "internal error: RuntimeError: the model fell over"
    monkeypatch.undo()
    assert live.json("/api/generate", {"prompt": "a person walks", "length": 40})[0] == 200


def test_load_50_requests_from_8_clients_every_one_answered(live, record_property):
    """50 generate requests (196 frames, batch 1) from 8 concurrent clients: all 200, each
    answer the one its request asked for (its seed), none lost; latency percentiles reported."""
    seeds = list(range(1000, 1050))

    def one(seed):
        t0 = time.perf_counter()
        status, doc = live.json("/api/generate", {"prompt": "a person walks", "length": 196,
                                                  "seed": seed})
        return status, doc.get("seed"), time.perf_counter() - t0

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=8) as pool:
        results = list(pool.map(one, seeds))
    wall = time.perf_counter() - t0
    assert [r[0] for r in results] == [200] * 50
    assert sorted(r[1] for r in results) == seeds  # every request answered once, none lost
    latency = np.asarray([r[2] for r in results])
    figures = {"requests": 50, "clients": 8, "failed": 0, "wall_s": round(wall, 3),
               **{f"p{q}_s": round(float(np.percentile(latency, q)), 4) for q in (50, 95, 99)},
               "max_s": round(float(latency.max()), 4)}
    record_property("load_test", figures)
    print("load test:", json.dumps(figures))
