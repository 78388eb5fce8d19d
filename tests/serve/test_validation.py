"""Request checks of `tcat2m serve` (pure: no model, no socket)."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from tcat2m_jax.config import load_config
from tcat2m_jax.serve.validation import (
    Limits,
    RequestError,
    check_edit,
    check_generate,
    decode_array,
    encode_array,
    parse_json_body,
)

DATA = load_config("tiny").data  # 40-196 frames, multiples of 4, 263 features
LIMITS = Limits(max_samples=4)


def refused(fn, *args) -> RequestError:
    with pytest.raises(RequestError) as e:
        fn(*args)
    return e.value


def test_generate_defaults_and_rounding():
    req = check_generate({"prompt": "  a person\n walks  "}, DATA, LIMITS)
    assert (req.prompt, req.length, req.seed, req.guidance_scale, req.num_samples,
            req.encoding) == ("a person walks", None, None, None, 1, "base64")
    req = check_generate({"prompt": "x", "length": 121.0, "seed": 7, "guidance_scale": 2,
                          "num_samples": 4, "encoding": "lists"}, DATA, LIMITS)
    assert (req.length, req.seed, req.guidance_scale, req.num_samples) == (120, 7, 2.0, 4)
    assert check_generate({"prompt": "x", "length": "estimate"}, DATA, LIMITS).length is None


def test_cond_scale_and_its_old_name_guidance_scale():
    for check, doc in ((check_generate, {"prompt": "x"}),
                       (check_edit, {"prompt": "x", "start": 0, "end": 40,
                                     "motion": {"id": "0123456789abcdef"}})):
        req = check({**doc, "cond_scale": 2.5}, DATA, LIMITS)
        assert (req.cond_scale, req.old_name) == (2.5, False)
        req = check({**doc, "guidance_scale": 2.5}, DATA, LIMITS)  # accepted for one release
        assert (req.cond_scale, req.old_name) == (2.5, True)
        assert (check(doc, DATA, LIMITS).cond_scale, check(doc, DATA, LIMITS).old_name) == \
            (None, False)
        e = refused(check, {**doc, "cond_scale": 2, "guidance_scale": 2}, DATA, LIMITS)
        assert e.status == 400 and "cond_scale/guidance_scale: expected one" in e.message
        e = refused(check, {**doc, "cond_scale": 21}, DATA, LIMITS)
        assert e.message.startswith("cond_scale: expected a number in [0, 20], got 21")
        e = refused(check, {**doc, "cond_scale": True}, DATA, LIMITS)
        assert e.message.startswith("cond_scale: expected a number, got True")


@pytest.mark.parametrize("doc, message", [
    ({}, "prompt: required"),
    ({"prompt": 3}, "prompt: expected a string, got int"),
    ({"prompt": " \n "}, "prompt: expected a non-empty sentence"),
    ({"prompt": "x" * 301}, "prompt: 301 characters, expected at most 300"),
    ({"prompt": "x", "length": 20}, "length: 20 frames (rounded to 20) is outside [40, 196]"),
    ({"prompt": "x", "length": 400}, "is outside [40, 196]"),
    ({"prompt": "x", "length": "long"}, "length: expected a number of frames or \"estimate\""),
    ({"prompt": "x", "length": True}, "length: expected a number of frames"),
    ({"prompt": "x", "num_samples": 5}, "num_samples: expected an integer in [1, 4], got 5"),
    ({"prompt": "x", "num_samples": 0}, "num_samples: expected an integer in [1, 4], got 0"),
    ({"prompt": "x", "num_samples": 1.5}, "num_samples: expected an integer, got 1.5"),
    ({"prompt": "x", "seed": -1}, "seed: expected an integer in [0, 4294967295]"),
    ({"prompt": "x", "seed": "1"}, "seed: expected an integer, got '1'"),
    ({"prompt": "x", "guidance_scale": 25}, "guidance_scale: expected a number in [0, 20]"),
    ({"prompt": "x", "guidance_scale": "4"}, "guidance_scale: expected a number, got '4'"),
    ({"prompt": "x", "encoding": "xml"}, "encoding: expected one of base64, lists"),
    ({"prompt": "x", "path": "/etc/passwd"}, "path: unknown field (expected some of prompt"),
])
def test_generate_refuses_each_bad_field_with_400_naming_it(doc, message):
    e = refused(check_generate, doc, DATA, LIMITS)
    assert e.status == 400 and message in e.message, e.message


@pytest.mark.parametrize("body, content_type, status, message", [
    (b"{}", "text/plain", 415, "Content-Type: expected application/json, got text/plain"),
    (b"{}", None, 415, "got none"),
    (b"{bad", "application/json", 400, "body: invalid JSON"),
    (b"\xff\xfe", "application/json", 400, "body: expected UTF-8"),
    (b"[1, 2]", "application/json", 400, "body: expected a JSON object, got list"),
])
def test_body_must_be_a_json_object(body, content_type, status, message):
    e = refused(parse_json_body, body, content_type)
    assert e.status == status and message in e.message
    assert parse_json_body(b'{"a": 1}', "application/json; charset=utf-8") == {"a": 1}


def test_arrays_round_trip_exactly_in_both_encodings():
    x = np.random.default_rng(0).normal(size=(5, 3, 2)).astype(np.float32)
    np.testing.assert_array_equal(decode_array(encode_array(x, "base64"), "a"), x)
    np.testing.assert_allclose(decode_array(encode_array(x, "lists"), "a"), x, atol=5e-7)
    doc = encode_array(x, "base64")
    assert doc["shape"] == [5, 3, 2] and len(base64.b64decode(doc["data"])) == 4 * x.size


@pytest.mark.parametrize("value, message", [
    ({"dtype": "float64", "shape": [1], "data": ""}, "expected {\"dtype\": \"float32\""),
    ({"dtype": "float32", "shape": [2], "data": "AAAA"}, "3 bytes, expected 8"),
    ({"dtype": "float32", "shape": [-1], "data": ""}, "a.shape: expected a list of sizes"),
    ({"dtype": "float32", "shape": [1], "data": "!!"}, "a.data: not valid base64"),
    ([[1, 2], [3]], "a: expected nested lists of numbers of one shape"),
    ([["1", "2"]], "a: expected nested lists of numbers of one shape"),
    ([[1.0, float("nan")]], "a: contains NaN or inf"),
    ("AAAA", "a: expected an encoded array, got str"),
])
def test_bad_arrays_are_refused(value, message):
    e = refused(decode_array, value, "a")
    assert e.status == 400 and message in e.message, e.message


def test_edit_takes_features_or_a_motion_reference():
    feats = np.zeros((60, DATA.feature_dim), np.float32)
    req = check_edit({"prompt": "jump", "start": 10, "end": 30,
                      "features": encode_array(feats, "base64")}, DATA, LIMITS)
    assert req.features.shape == (60, 263) and req.motion is None
    req = check_edit({"prompt": "jump", "start": 0, "end": 8,
                      "motion": {"id": "0123456789abcdef", "sample": 1}}, DATA, LIMITS)
    assert req.motion == ("0123456789abcdef", 1) and req.features is None


@pytest.mark.parametrize("change, message", [
    ({"start": None}, "start: required"),
    ({"end": 10}, "start/end: expected start < end, got 10, 10"),
    ({"start": -1}, "start: expected an integer in [0, 2000]"),
    ({"end": 61}, "end: 61 is past the motion's 60 frames"),
    ({"motion": {"id": "0123456789abcdef"}}, "features/motion: expected exactly one"),
    ({"features": None, "motion": {"id": "../etc"}}, "motion.id: expected 16 hex digits"),
    ({"features": None, "motion": "abc"}, "motion: expected {\"id\": ID"),
    ({"features": [[0.0] * 10] * 60}, "features: expected shape [T, 263], got [60, 10]"),
    ({"features": [[0.0] * 263] * 30}, "features: 30 frames, expected [40, 2000]"),
])
def test_edit_refuses_each_bad_field(change, message):
    doc = {"prompt": "jump", "start": 10, "end": 30, "features": [[0.0] * 263] * 60}
    doc.update(change)
    doc = {k: v for k, v in doc.items() if v is not None}
    e = refused(check_edit, doc, DATA, LIMITS)
    assert e.status == 400 and message in e.message, e.message
