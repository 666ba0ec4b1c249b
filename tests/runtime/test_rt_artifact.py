"""Artifact writing, loading and rejection. Every rejection must name its key path."""

from __future__ import annotations

import copy
import hashlib
import json
import os

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from rt_helpers import make_doc

from jaxacrobot.runtime import ArtifactError, checksum, from_document, load_artifact, write_artifact
from jaxacrobot.runtime.artifact import LinearController, StateFeedback, discretize, expm


def test_round_trip_every_example(any_doc, artifact_file):
    path = artifact_file(any_doc)
    art = load_artifact(path)
    assert art.format_version == 2
    assert art.sha256 == json.loads(path.read_text())["sha256"]
    np.testing.assert_array_equal(art.set_point.x_eq, any_doc["controller"]["x_eq"])
    assert art.actuator.mode == any_doc["actuator"]["mode"]
    if any_doc["controller"]["kind"] == "linear":
        assert isinstance(art.controller, LinearController)
        assert art.controller.Ad.shape == (19, 19)
        np.testing.assert_array_equal(art.controller.Ad, any_doc["controller"]["discrete"]["Ad"])
    else:
        assert isinstance(art.controller, StateFeedback)
        assert art.controller.K.shape == (4,)
    # Arrays are read-only: the artifact is frozen all the way down.
    with pytest.raises(ValueError):
        art.set_point.x_eq[0] = 0.0


def test_checksum_is_sha256_of_canonical_json(artifact_file):
    doc = make_doc()
    path = artifact_file(doc)
    stored = json.loads(path.read_text())
    body = {k: v for k, v in stored.items() if k != "sha256"}
    canon = json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    assert stored["sha256"] == hashlib.sha256(canon).hexdigest() == checksum(doc)


def test_flat_gain_and_numpy_values_accepted(artifact_file):
    doc = make_doc()
    doc["controller"]["K"] = np.array([1.0, 2.0, 3.0, 4.0])  # flat (4,), numpy
    doc["controller"]["u_eq"] = np.float64(0.25)
    art = load_artifact(artifact_file(doc))
    np.testing.assert_array_equal(art.controller.K, [1, 2, 3, 4])
    assert art.set_point.u_eq == 0.25


@pytest.mark.parametrize("edit", ["value", "key_order_and_whitespace"])
def test_checksum_tamper_detection(artifact_file, edit):
    path = artifact_file(make_doc())
    doc = json.loads(path.read_text())
    if edit == "value":
        doc["limits"]["torque_max"] = 4.5  # still a valid value: only the checksum catches it
        path.write_text(json.dumps(doc))
        with pytest.raises(ArtifactError, match=r"^sha256: checksum mismatch"):
            load_artifact(path)
    else:  # reformatting the file is not tampering
        path.write_text(json.dumps(doc, indent=4, sort_keys=False))
        load_artifact(path)


def test_tampered_bytes_in_matrix(artifact_file):
    path = artifact_file(make_doc("hinf"))
    doc = json.loads(path.read_text())
    # A change in the discrete controller that keeps it consistent with the continuous one is
    # impossible to fake without the checksum: tweak the continuous D and Dd together.
    doc["controller"]["D"][0][0] += 1.0
    doc["controller"]["discrete"]["Dd"][0][0] += 1.0
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match=r"^sha256:"):
        load_artifact(path)


def _set(doc, path, value):
    keys = path.split(".")
    d = doc
    for k in keys[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value


_DELETE = object()

# (document kind, key path to edit, new value, expected message prefix)
BAD_CASES = [
    ("lqr", "format", "something.else", "format: expected"),
    ("lqr", "format_version", 1, "format_version: unsupported version 1 (this runtime reads 2; re-export"),
    ("lqr", "format_version", True, "format_version: unsupported"),
    ("lqr", "jaxacrobot_version", 1, "jaxacrobot_version: expected a string"),
    ("lqr", "model", [1, 2], "model: expected an object"),
    ("lqr", "model.m1", float("inf"), "model.m1: must be finite"),
    ("lqr", "extra", 1, "extra: unknown key"),
    ("lqr", "velocity_filter", _DELETE, "velocity_filter: missing required key"),
    ("lqr", "set_point", {"x_eq": [0.7, 0.0, 0.0, 0.0], "u_eq": 0.5}, "set_point: unknown key"),
    ("lqr", "controller.x_eq", [0.7, 0.0, 0.0], "controller.x_eq: expected shape (4,), got (3,)"),
    ("lqr", "controller.x_eq", [0.7, 0.0, "a", 0.0], "controller.x_eq: expected a number"),
    ("lqr", "controller.x_eq", [3.0, 0.0, 0.0, 0.0], "controller.x_eq: q1 = 3.0 outside"),
    ("lqr", "controller.x_eq", _DELETE, "controller.x_eq: missing required key"),
    ("lqr", "controller.u_eq", 6.0, "controller.u_eq: |u_eq| = 6.0 exceeds limits.torque_max"),
    ("lqr", "controller.u_eq", True, "controller.u_eq: expected a number, got bool"),
    ("hinf", "controller.u_eq", _DELETE, "controller.u_eq: missing required key"),
    ("lqr", "controller.bogus", 1, "controller.bogus: unknown key"),
    ("lqr", "controller.kind", "pid", "controller.kind: expected one of"),
    ("lqr", "controller.K", [1.0, 2.0, 3.0], "controller.K: expected shape (4,), got (3,)"),
    ("lqr", "controller.K", [[1.0, 2.0, 3.0, 4.0]], "controller.K: expected shape (4,), got (1, 4)"),
    ("lqr", "controller.K", [[1.0, 2.0], [3.0]], "controller.K: ragged"),
    ("lqr", "controller.dt", 0.0, "controller.dt: must be > 0"),
    ("lqr", "controller.dt", _DELETE, "controller.dt: missing required key"),
    ("lqr", "controller.Ad", [[1.0]], "controller.Ad: unknown key"),
    ("hinf", "controller.A", [[1.0, 2.0]], "controller.A: expected a square matrix"),
    ("hinf", "controller.C", [[0.0] * 18], "controller.C: expected shape (1, 19), got (1, 18)"),
    ("hinf", "controller.discrete.method", "euler", "controller.discrete.method: expected one of"),
    ("hinf", "controller.discrete.dt", -1e-3, "controller.discrete.dt: must be > 0"),
    ("hinf", "controller.discrete.dt", 2e-3, "controller.discrete: (Ad, Bd, Cd, Dd) is not the zoh"),
    ("hinf", "controller.discrete.Dd", [[0.0, 0.0, 0.0, 0.0]], "controller.discrete: (Ad, Bd, Cd, Dd)"),
    ("hinf", "controller.discrete.Cd", _DELETE, "controller.discrete.Cd: missing required key"),
    ("lqr", "limits.torque_max", -1.0, "limits.torque_max: must be > 0"),
    ("lqr", "limits.valve_max", 1.5, "limits.valve_max: must be in (0, 1]"),
    ("lqr", "limits.q1_max", -0.5, "limits.q1_max: must exceed limits.q1_min"),
    ("lqr", "limits.q2_min", 2.0, "limits.q2_max: must exceed limits.q2_min"),
    ("lqr", "limits.p_max", 1e4, "limits.p_max: must exceed limits.p_min"),
    ("lqr", "limits.max_frame_age_s", 5e-4, "limits.max_frame_age_s: must exceed the controller period"),
    ("lqr", "limits.max_step_s", 0.0, "limits.max_step_s: must be > 0"),
    ("lqr", "limits.valve_safe", -1.2, "limits.valve_safe: must lie in"),
    ("lqr", "limits.p_min", float("nan"), "limits.p_min: must be finite"),
    ("lqr", "limits.q2_max", _DELETE, "limits.q2_max: missing required key"),
    ("lqr", "velocity_filter.cutoff_hz", 0.0, "velocity_filter.cutoff_hz: must be > 0"),
    ("lqr", "actuator.mode", "hydraulic", "actuator.mode: expected one of"),
    ("lqr", "actuator.force_loop", _DELETE, "actuator.force_loop: missing required key"),
    ("lqr", "actuator.cylinder.B", 0.0, "actuator.cylinder.B: must be > 0"),
    ("lqr", "actuator.cylinder.S0", 0.25, "actuator.cylinder: piston position x(limits.q2_min"),
    ("lqr", "actuator.cylinder.stroke", 0.05, "actuator.cylinder: piston position x(limits.q2_max"),
    # With A/B = D/E, s = q2 and the moment arm vanishes at q2 = 0, inside [-1, 1].
    ("lqr", "actuator.cylinder.A", 0.02, "actuator.cylinder: moment arm J(q2) vanishes"),
    ("lqr", "actuator.pneumatic.A1", -1e-4, "actuator.pneumatic.A1: must be > 0"),
    ("lqr", "actuator.pneumatic.V20", 0.0, "actuator.pneumatic.V20: must be > 0"),
    ("lqr", "actuator.pneumatic.Ps", 1e5, "actuator.pneumatic.Ps: supply must exceed P0"),
    ("lqr", "actuator.pneumatic.k", 1.0, "actuator.pneumatic.k: ratio of specific heats"),
    ("lqr", "actuator.pneumatic.Tgas", 293.0, "actuator.pneumatic.Tgas: unknown key"),
    ("lqr", "actuator.force_loop.kp", -1.0, "actuator.force_loop.kp: must be >= 0"),
    ("torque", "actuator.cylinder", {}, "actuator.cylinder: unknown key"),
]


@pytest.mark.parametrize("kind,path,value,message", BAD_CASES,
                         ids=[f"{c[1]}={c[2]!r}"[:60] for c in BAD_CASES])
def test_bad_documents_name_their_key(kind, path, value, message, artifact_file, tmp_path):
    if kind == "torque":
        doc = make_doc("lqr", "torque")
        if path == "actuator.cylinder":
            doc["actuator"]["cylinder"] = make_doc()["actuator"]["cylinder"]
            value = doc["actuator"]["cylinder"]
    else:
        doc = make_doc(kind)
    # Case "limits.q2_min = 2.0" needs q2_max < q2_min but x_eq inside, so edit q2_min only.
    _set(doc, path, value)
    with pytest.raises(ArtifactError) as info:
        from_document(doc, verify_checksum=False)
    assert str(info.value).startswith(message), str(info.value)
    # write_artifact validates first and writes nothing.
    target = tmp_path / "bad.json"
    with pytest.raises(ArtifactError):
        write_artifact(doc, target)
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_shape_message_matches_spec():
    doc = make_doc("hinf")
    doc["controller"]["discrete"]["Ad"] = [row[:18] for row in doc["controller"]["discrete"]["Ad"]]
    with pytest.raises(ArtifactError, match=r"^controller\.discrete\.Ad: expected shape \(19, 19\), "
                                            r"got \(19, 18\)$"):
        from_document(doc, verify_checksum=False)


def test_nonfinite_matrix_entry_named():
    doc = make_doc("hinf")
    doc["controller"]["B"][3][2] = float("nan")
    with pytest.raises(ArtifactError, match=r"^controller\.B: non-finite entry at index \(3, 2\)"):
        from_document(doc, verify_checksum=False)


@pytest.mark.parametrize("text,match", [
    ('{"format": NaN}', "non-standard JSON constant NaN"),
    ("not json", "invalid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"format_version": 1}', "format: missing required key"),
])
def test_malformed_files(tmp_path, text, match):
    path = tmp_path / "x.json"
    path.write_text(text)
    with pytest.raises(ArtifactError, match=match):
        load_artifact(path)


def test_huge_number_in_file_is_rejected_as_nonfinite(artifact_file):
    path = artifact_file(make_doc())
    text = path.read_text().replace('"torque_max": 5.0', '"torque_max": 1e999')
    path.write_text(text)
    with pytest.raises(ArtifactError, match=r"^limits\.torque_max: must be finite"):
        load_artifact(path)


def test_missing_checksum(artifact_file):
    path = artifact_file(make_doc())
    doc = json.loads(path.read_text())
    del doc["sha256"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match=r"^sha256: missing required key"):
        load_artifact(path)


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    path = tmp_path / "c.json"
    write_artifact(make_doc("lqr"), path)
    first = load_artifact(path).sha256
    write_artifact(make_doc("hinf"), path)
    assert load_artifact(path).sha256 != first
    assert sorted(os.listdir(tmp_path)) == ["c.json"]


def test_artifact_has_no_pickle(artifact_file):
    text = artifact_file(make_doc("hinf")).read_text()
    json.loads(text)  # plain JSON all the way
    assert "pickle" not in text


# ---- discretization helpers against scipy (tolerance: float64 round-off, 1e-10 relative) ----


def test_expm_matches_scipy():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.3, 5.0, 40.0):
        M = scale * rng.standard_normal((6, 6))
        ref = scipy.linalg.expm(M)
        np.testing.assert_allclose(expm(M), ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("method,scipy_method", [("zoh", "zoh"), ("tustin", "bilinear")])
def test_discretize_matches_scipy(method, scipy_method):
    rng = np.random.default_rng(2)
    A = rng.standard_normal((5, 5)) - 3 * np.eye(5)
    B, C, D = rng.standard_normal((5, 4)), rng.standard_normal((1, 5)), rng.standard_normal((1, 4))
    ours = discretize(A, B, C, D, 1e-3, method)
    ref = scipy.signal.cont2discrete((A, B, C, D), 1e-3, method=scipy_method)[:4]
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


def test_tustin_and_similar_realization_accepted():
    doc = make_doc("hinf", method="tustin", n_states=6)
    art = from_document(doc, verify_checksum=False)
    assert art.controller.method == "tustin"
    # A similarity transform of the discrete realization is the same controller.
    c = doc["controller"]["discrete"]
    T = np.diag(np.arange(1.0, 7.0)) + 0.1
    Ti = np.linalg.inv(T)
    c["Ad"] = (T @ np.array(c["Ad"]) @ Ti).tolist()
    c["Bd"] = (T @ np.array(c["Bd"])).tolist()
    c["Cd"] = (np.array(c["Cd"]) @ Ti).tolist()
    from_document(copy.deepcopy(doc), verify_checksum=False)
    # ... but not the zoh discretization labelled tustin.
    c["method"] = "zoh"
    with pytest.raises(ArtifactError, match=r"^controller\.discrete: .* not the zoh"):
        from_document(doc, verify_checksum=False)
