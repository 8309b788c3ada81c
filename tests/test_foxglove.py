"""Tests of the Foxglove visualization messages (``icrsync_cli.logs.foxglove``).

Every message is validated against its registered JSON Schema; the geometry is
checked (transforms, ICR sphere, axis lines); the path thinner is checked for its
bound; and, when :class:`icrsync_cli.logs.logio.LogWriter` is available, the messages are
written to an MCAP file and read back with the plain ``mcap`` reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator

from icrsync_cli.logs import foxglove as fx

EXOMARS_NAMES = ["FL", "FR", "CL", "CR", "RL", "RR"]
EXOMARS = np.array(
    [[0.68, 0.60], [0.68, -0.60], [0.0, 0.60], [0.0, -0.60], [-0.68, 0.60], [-0.68, -0.60]]
)

VALIDATORS = {topic: Draft202012Validator(schema) for topic, (_, schema) in fx.SCHEMAS.items()}


# --------------------------------------------------------------------------- helpers


def aligned_angles(positions: np.ndarray, icr: tuple[float, float]) -> np.ndarray:
    """Steering angles whose axes (-sin s, cos s) through each wheel meet at ``icr``."""
    d = np.asarray(icr)[None, :] - positions
    s = np.arctan2(-d[:, 0], d[:, 1])
    # Same axis, angle folded into [-pi/2, pi/2).
    return (s + math.pi / 2) % math.pi - math.pi / 2


def icr_n(x: float, y: float) -> np.ndarray:
    n = np.array([x, y, 1.0])
    return n / np.linalg.norm(n)


def random_rover(seed: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-1.5, 1.5, 4), rng.uniform(-1.0, 1.0, 4)])
    ang = rng.uniform(-math.pi / 2, math.pi / 2, 4)
    return ["w0", "w1", "w2", "w3"], pos, ang


def cases() -> list[tuple[str, list[str], np.ndarray, np.ndarray, np.ndarray]]:
    """(label, names, positions, angles, icr_n) scenes covering the interesting ICRs."""
    out = []
    s = aligned_angles(EXOMARS, (0.3, 2.5))
    out.append(("exomars-turn", EXOMARS_NAMES, EXOMARS, s, icr_n(0.3, 2.5)))
    out.append(
        (
            "exomars-straight",
            EXOMARS_NAMES,
            EXOMARS,
            np.full(6, 0.2),
            np.array([-math.sin(0.2), math.cos(0.2), 0.0]),
        )
    )
    s = aligned_angles(EXOMARS, (0.0, 0.0))
    out.append(("exomars-point-turn", EXOMARS_NAMES, EXOMARS, s, np.array([0.0, 0.0, -1.0])))
    out.append(("exomars-far", EXOMARS_NAMES, EXOMARS, np.zeros(6), icr_n(0.0, 80.0)))
    out.append(("exomars-unknown", EXOMARS_NAMES, EXOMARS, np.zeros(6), np.full(3, np.nan)))
    names, pos, ang = random_rover(7)
    out.append(("random-4", names, pos, ang, icr_n(-1.2, 3.4)))
    names, pos, _ = random_rover(11)
    out.append(("random-4-aligned", names, pos, aligned_angles(pos, (2.0, -4.0)), icr_n(2, -4)))
    return out


CASES = cases()
CASE_IDS = [c[0] for c in CASES]


def assert_plain_json(o) -> None:
    """Only Python JSON types (no numpy scalars), no NaN/inf; round-trips exactly."""
    if isinstance(o, dict):
        for k, v in o.items():
            assert type(k) is str
            assert_plain_json(v)
    elif isinstance(o, list):
        for v in o:
            assert_plain_json(v)
    elif isinstance(o, float):
        assert type(o) is float and math.isfinite(o)
    else:
        assert type(o) in (int, str, bool) or o is None, type(o)


def validate(topic: str, msg: dict) -> None:
    assert_plain_json(msg)
    VALIDATORS[topic].validate(msg)
    assert json.loads(json.dumps(msg, allow_nan=False)) == msg


def ns(stamp: dict) -> int:
    return stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def qmul(a: dict, b: dict) -> dict:
    ax, ay, az, aw = a["x"], a["y"], a["z"], a["w"]
    bx, by, bz, bw = b["x"], b["y"], b["z"], b["w"]
    return {
        "x": aw * bx + ax * bw + ay * bz - az * by,
        "y": aw * by - ax * bz + ay * bw + az * bx,
        "z": aw * bz + ax * by - ay * bx + az * bw,
        "w": aw * bw - ax * bx - ay * by - az * bz,
    }


def qrot(q: dict, v) -> np.ndarray:
    """Rotate vector ``v`` by unit quaternion ``q``."""
    p = {"x": float(v[0]), "y": float(v[1]), "z": float(v[2]), "w": 0.0}
    conj = {"x": -q["x"], "y": -q["y"], "z": -q["z"], "w": q["w"]}
    r = qmul(qmul(q, p), conj)
    return np.array([r["x"], r["y"], r["z"]])


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def entities(scene: dict) -> dict[str, dict]:
    ids = [e["id"] for e in scene["entities"]]
    assert len(ids) == len(set(ids)), "entity ids must be unique"
    return {e["id"]: e for e in scene["entities"]}


def point_segment_distance(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    k = 0.0 if L2 == 0.0 else min(1.0, max(0.0, float((c - a) @ ab) / L2))
    return float(np.linalg.norm(c - (a + k * ab)))


def xy(p: dict) -> np.ndarray:
    return np.array([p["x"], p["y"]])


# --------------------------------------------------------------------------- schemas


def test_schema_names_and_topics():
    assert {t: name for t, (name, _) in fx.SCHEMAS.items()} == {
        "/tf": "foxglove.FrameTransform",
        "/scene": "foxglove.SceneUpdate",
        "/rover/path": "foxglove.PosesInFrame",
    }
    assert (fx.TF_TOPIC, fx.SCENE_TOPIC, fx.PATH_TOPIC) == ("/tf", "/scene", "/rover/path")


@pytest.mark.parametrize("topic", sorted(fx.SCHEMAS))
def test_schemas_are_valid_json_schemas(topic):
    name, schema = fx.SCHEMAS[topic]
    Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["title"] == name
    assert schema["type"] == "object"
    json.dumps(schema, allow_nan=False)  # serializable as the MCAP schema record


def test_scene_schema_fields_match_foxglove():
    _, schema = fx.SCHEMAS["/scene"]
    assert schema["required"] == ["deletions", "entities"]
    entity = schema["properties"]["entities"]["items"]
    assert entity["required"] == [
        "timestamp",
        "frame_id",
        "id",
        "lifetime",
        "frame_locked",
        "metadata",
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ]
    line = entity["properties"]["lines"]["items"]
    assert [(o["title"], o["const"]) for o in line["properties"]["type"]["oneOf"]] == [
        ("LINE_STRIP", 0),
        ("LINE_LOOP", 1),
        ("LINE_LIST", 2),
    ]
    ts = entity["properties"]["timestamp"]
    assert ts["properties"]["sec"]["type"] == ts["properties"]["nsec"]["type"] == "integer"
    _, tf = fx.SCHEMAS["/tf"]
    assert tf["required"] == [
        "timestamp",
        "parent_frame_id",
        "child_frame_id",
        "translation",
        "rotation",
    ]


def test_schemas_reject_bad_messages():
    tf = fx.frame_transforms(1.0, [0, 0, 0], ["a"], [[1.0, 0.0]], [0.0])[0]
    bad = json.loads(json.dumps(tf))
    bad["timestamp"]["nsec"] = 0.5
    assert not VALIDATORS["/tf"].is_valid(bad)
    bad = json.loads(json.dumps(tf))
    bad["rotation"]["w"] = None  # what a non-finite float would be written as
    assert not VALIDATORS["/tf"].is_valid(bad)
    scene = fx.scene_update(1.0, ["a"], [[1.0, 0.0]], [0.0], icr_n(1.0, 2.0))
    bad = json.loads(json.dumps(scene))
    bad["entities"][-2]["lines"][0]["type"] = 3
    assert not VALIDATORS["/scene"].is_valid(bad)


# --------------------------------------------------------------------------- time


@pytest.mark.parametrize(
    "t", [0.0, 1e-9, 0.2, 0.30000000000000004, 1.5, 12.3456789, 999.9999999995, 1e6 + 0.1]
)
def test_time_stamp_matches_log_time(t):
    st = fx.time_stamp(t)
    assert type(st["sec"]) is int and type(st["nsec"]) is int
    assert 0 <= st["nsec"] < 1_000_000_000
    assert ns(st) == round(t * 1e9)


def test_time_stamp_many_periods():
    for k in range(20000):
        t = k * 0.2
        assert ns(fx.time_stamp(t)) == round(t * 1e9)


@pytest.mark.parametrize("t", [-1e-3, math.nan, math.inf])
def test_time_stamp_rejects_bad_times(t):
    with pytest.raises(ValueError):
        fx.time_stamp(t)


# --------------------------------------------------------------------------- transforms


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_frame_transforms(case):
    _, names, pos, ang, _ = case
    t = 3.7
    pose = np.array([1.5, -2.25, 2.8])
    tfs = fx.frame_transforms(t, pose, names, pos, ang)
    assert len(tfs) == 1 + len(names)
    for tf in tfs:
        validate("/tf", tf)
        assert ns(tf["timestamp"]) == round(t * 1e9)

    base = tfs[0]
    assert (base["parent_frame_id"], base["child_frame_id"]) == ("odom", "base_link")
    assert base["translation"] == {"x": 1.5, "y": -2.25, "z": 0.0}
    q0 = base["rotation"]
    assert base["rotation"]["x"] == base["rotation"]["y"] == 0.0
    assert math.isclose(wrap(2 * math.atan2(q0["z"], q0["w"])), wrap(pose[2]), abs_tol=1e-12)

    for tf, name, p, s in zip(tfs[1:], names, pos, ang, strict=True):
        assert tf["parent_frame_id"] == "base_link"
        assert tf["child_frame_id"] == f"wheel_{name}" == fx.wheel_frame(name)
        assert tf["translation"] == {"x": p[0], "y": p[1], "z": 0.0}
        q = tf["rotation"]
        assert math.isclose(sum(v * v for v in q.values()), 1.0, rel_tol=1e-12)
        # The wheel's x axis (rolling direction) is at angle s in base_link ...
        fwd = qrot(q, [1, 0, 0])
        assert np.allclose(fwd, [math.cos(s), math.sin(s), 0.0], atol=1e-12)
        # ... its y axis is the steering axis direction (-sin s, cos s) ...
        assert np.allclose(qrot(q, [0, 1, 0]), [-math.sin(s), math.cos(s), 0], atol=1e-12)
        # ... and composed with odom -> base_link it points at yaw + s in odom.
        qc = qmul(q0, q)
        heading = math.atan2(*qrot(qc, [1, 0, 0])[[1, 0]])
        assert math.isclose(wrap(heading - pose[2] - s), 0.0, abs_tol=1e-12)
        assert math.isclose(
            wrap(2 * math.atan2(qc["z"], qc["w"]) - pose[2] - s), 0.0, abs_tol=1e-12
        )


def test_frame_transforms_accept_numpy_scalars_and_lists():
    tfs = fx.frame_transforms(
        np.float64(0.4),
        [np.float32(1.0), 2, np.float64(0.1)],
        ("a", "b"),
        [[0, 1], [0, -1]],
        np.array([0.0, 0.5], dtype=np.float32),
    )
    for tf in tfs:
        validate("/tf", tf)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pose_xy_yaw": [0.0, 0.0]},
        {"pose_xy_yaw": [0.0, math.nan, 0.0]},
        {"wheel_positions": [[0.0, 1.0]]},
        {"steering_angles": [0.0, math.inf]},
        {"wheel_names": ["a", "a"]},
        {"steering_angles": [0.0]},
    ],
)
def test_frame_transforms_reject_bad_input(kwargs):
    args = {
        "t": 1.0,
        "pose_xy_yaw": [0.0, 0.0, 0.0],
        "wheel_names": ["a", "b"],
        "wheel_positions": [[0.0, 1.0], [0.0, -1.0]],
        "steering_angles": [0.0, 0.0],
    }
    args.update(kwargs)
    with pytest.raises(ValueError):
        fx.frame_transforms(**args)


# --------------------------------------------------------------------------- scene


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_scene_update_validates_and_is_stable(case):
    _, names, pos, ang, n = case
    scene = fx.scene_update(2.5, names, pos, ang, n)
    validate("/scene", scene)
    ents = entities(scene)
    expected = {"chassis"} | {f"wheel/{w}" for w in names} | {f"axis/{w}" for w in names}
    assert expected <= set(ents) <= expected | {"icr"}
    for e in scene["entities"]:
        assert ns(e["timestamp"]) == round(2.5 * 1e9)
        assert e["lifetime"] == {"sec": 0, "nsec": 0}
        assert e["frame_locked"] is True
    for w in names:
        assert ents[f"wheel/{w}"]["frame_id"] == f"wheel_{w}"
        assert ents[f"axis/{w}"]["frame_id"] == "base_link"
    assert ents["chassis"]["frame_id"] == "base_link"
    # The same ids come back at another time with other angles (entities are replaced).
    again = fx.scene_update(2.7, names, pos, ang + 0.01, n)
    assert [e["id"] for e in again["entities"]] == [e["id"] for e in scene["entities"]]


def test_chassis_spans_wheels():
    scene = fx.scene_update(0.0, EXOMARS_NAMES, EXOMARS, np.zeros(6), icr_n(0, 3))
    cube = entities(scene)["chassis"]["cubes"][0]
    assert xy(cube["pose"]["position"]) == pytest.approx([0.0, 0.0])
    assert cube["size"]["x"] == pytest.approx(1.36 + 0.2)
    assert cube["size"]["y"] == pytest.approx(1.2 + 0.2)
    assert 0 < cube["size"]["z"] < 0.2  # thin
    given = fx.scene_update(
        0.0, EXOMARS_NAMES, EXOMARS, np.zeros(6), icr_n(0, 3), chassis_size=(1.5, 1.1)
    )
    size = entities(given)["chassis"]["cubes"][0]["size"]
    assert (size["x"], size["y"]) == (1.5, 1.1)


def test_wheel_cylinder_axis_is_wheel_y():
    scene = fx.scene_update(0.0, EXOMARS_NAMES, EXOMARS, np.zeros(6), icr_n(0, 3))
    for w in EXOMARS_NAMES:
        cyl = entities(scene)[f"wheel/{w}"]["cylinders"][0]
        axis = qrot(cyl["pose"]["orientation"], [0, 0, 1])  # cylinder axis is its local z
        assert np.allclose(np.abs(axis), [0, 1, 0], atol=1e-12)
        assert qrot(cyl["pose"]["orientation"], [1, 0, 0]) == pytest.approx([1, 0, 0])
        assert xy(cyl["pose"]["position"]) == pytest.approx([0, 0])
        assert cyl["size"]["x"] == cyl["size"]["y"] > cyl["size"]["z"] > 0


@pytest.mark.parametrize(
    "n",
    [
        np.array([0.0, 1.0, 0.0]),
        np.array([-math.sin(0.3), math.cos(0.3), 0.0]),
        np.array([0.0, 1.0, 1e-12]),
        icr_n(0.0, 80.0),  # beyond the 50 m drawing limit
        np.full(3, math.nan),
        np.zeros(3),
    ],
)
def test_icr_absent_at_infinity(n):
    assert fx.icr_point(n) is None
    scene = fx.scene_update(1.0, EXOMARS_NAMES, EXOMARS, np.full(6, 0.3), n)
    validate("/scene", scene)
    assert "icr" not in entities(scene)
    assert all(not e["spheres"] for e in scene["entities"])
    # A previously drawn sphere is removed.
    assert scene["deletions"] == [
        {"timestamp": fx.time_stamp(1.0), "type": fx.DELETE_MATCHING_ID, "id": "icr"}
    ]
    # Axis lines are drawn +-5 m both ways from each wheel.
    for w, p in zip(EXOMARS_NAMES, EXOMARS, strict=True):
        a, b = (xy(q) for q in entities(scene)[f"axis/{w}"]["lines"][0]["points"])
        assert np.linalg.norm(b - a) == pytest.approx(10.0)
        assert (a + b) / 2 == pytest.approx(p)
        assert (b - a) / 10 == pytest.approx([-math.sin(0.3), math.cos(0.3)])


@pytest.mark.parametrize(
    "c, n",
    [
        ((0.3, 2.5), icr_n(0.3, 2.5)),
        ((0.3, 2.5), -2.0 * icr_n(0.3, 2.5)),  # any scale and sign
        ((-4.0, -1.0), icr_n(-4.0, -1.0)),
        ((0.0, 0.0), np.array([0.0, 0.0, 1.0])),
        ((0.0, 49.0), icr_n(0.0, 49.0)),
    ],
)
def test_icr_sphere_at_icr(c, n):
    assert fx.icr_point(n) == pytest.approx(c, abs=1e-12)
    scene = fx.scene_update(1.0, EXOMARS_NAMES, EXOMARS, aligned_angles(EXOMARS, c), n)
    ent = entities(scene)["icr"]
    assert ent["frame_id"] == "base_link"
    assert scene["deletions"] == []
    (sphere,) = ent["spheres"]
    pos = sphere["pose"]["position"]
    assert (pos["x"], pos["y"], pos["z"]) == pytest.approx((c[0], c[1], 0.0), abs=1e-12)
    assert sphere["size"]["x"] > 0


@pytest.mark.parametrize(
    "names, pos, c",
    [
        (EXOMARS_NAMES, EXOMARS, (0.3, 2.5)),
        (EXOMARS_NAMES, EXOMARS, (0.0, 0.0)),
        (EXOMARS_NAMES, EXOMARS, (-1.0, -7.5)),
        (EXOMARS_NAMES, EXOMARS, (0.68, 0.60)),  # pivot about a wheel
        (*random_rover(3)[:2], (1.7, 4.2)),
        (*random_rover(5)[:2], (-30.0, 12.0)),
    ],
)
def test_aligned_axis_lines_meet_at_icr(names, pos, c):
    scene = fx.scene_update(0.2, names, pos, aligned_angles(pos, c), icr_n(*c))
    ents = entities(scene)
    cc = np.asarray(c, dtype=float)
    for w, p in zip(names, pos, strict=True):
        line = ents[f"axis/{w}"]["lines"][0]
        assert line["type"] == fx.LINE_STRIP
        a, b = (xy(q) for q in line["points"])
        assert np.array_equal(a, p)  # starts at the wheel
        assert point_segment_distance(cc, a, b) <= 1e-9
        assert np.linalg.norm(b - cc) <= 1e-9


def test_misaligned_axis_lines_miss():
    c = (0.3, 2.5)
    ang = aligned_angles(EXOMARS, c)
    ang[0] += 0.1  # FL off by 0.1 rad
    scene = fx.scene_update(0.2, EXOMARS_NAMES, EXOMARS, ang, icr_n(*c))
    ents = entities(scene)
    ends = {w: xy(ents[f"axis/{w}"]["lines"][0]["points"][1]) for w in EXOMARS_NAMES}
    assert np.linalg.norm(ends["FL"] - np.asarray(c)) > 0.05
    for w in EXOMARS_NAMES[1:]:
        assert np.linalg.norm(ends[w] - np.asarray(c)) <= 1e-9
    # The FL line is still along FL's axis (foot of the ICR on that axis).
    a, b = EXOMARS[0], ends["FL"]
    u = np.array([-math.sin(ang[0]), math.cos(ang[0])])
    d = b - a
    assert abs(u[0] * d[1] - u[1] * d[0]) <= 1e-12
    assert float((np.asarray(c) - b) @ u) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- path


def test_path_thinner_bound_and_ends():
    th = fx.PathThinner(max_poses=500)
    empty = th.message(0.0)
    validate("/rover/path", empty)
    assert empty["poses"] == []
    rng = np.random.default_rng(0)
    first = None
    for k in range(10000):
        t, x, y, yaw = k * 0.2, *rng.normal(size=2), rng.uniform(-3, 3)
        th.add(t, x, y, yaw)
        if first is None:
            first = (x, y, yaw)
        assert len(th) <= 500
        if k % 997 == 0 or k == 9999:
            msg = th.message(t)
            validate("/rover/path", msg)
            assert msg["frame_id"] == "odom"
            assert ns(msg["timestamp"]) == round(t * 1e9)
            assert len(msg["poses"]) <= 500
            p0, pl = msg["poses"][0], msg["poses"][-1]
            assert xy(p0["position"]) == pytest.approx(first[:2], abs=0)
            assert xy(pl["position"]) == pytest.approx([x, y], abs=0)
            q = pl["orientation"]
            assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(yaw, abs=1e-12)
    assert th.stride > 1
    ts = [p[0] for p in th.poses()]
    assert ts == sorted(ts) and ts[0] == 0.0 and ts[-1] == pytest.approx(9999 * 0.2)
    # Evenly spaced apart from the latest pose.
    steps = np.diff(ts[:-1])
    assert np.allclose(steps, steps[0])
    assert len(th) > 250  # thinning keeps at least half the bound


@pytest.mark.parametrize("max_poses", [2, 3, 7, 64])
def test_path_thinner_small_bounds(max_poses):
    th = fx.PathThinner(max_poses=max_poses)
    for k in range(1000):
        th.add(float(k), float(k), 0.0, 0.0)
        poses = th.poses()
        assert len(poses) <= max_poses
        assert poses[0][0] == 0.0 and poses[-1][0] == float(k)


def test_path_thinner_rejects_bad_input():
    with pytest.raises(ValueError):
        fx.PathThinner(max_poses=1)
    with pytest.raises(ValueError):
        fx.PathThinner().add(0.0, math.nan, 0.0, 0.0)


# --------------------------------------------------------------------------- MCAP


def _writer_class():
    try:
        from icrsync_cli.logs.logio import LogWriter
    except ImportError:  # pragma: no cover - logio being written concurrently
        return None
    return LogWriter if hasattr(LogWriter, "register") else None


@pytest.mark.skipif(_writer_class() is None, reason="logio.LogWriter.register not available")
def test_write_and_read_with_mcap(tmp_path: Path):
    from mcap.reader import make_reader

    LogWriter = _writer_class()
    path = tmp_path / "run.mcap"
    th = fx.PathThinner(max_poses=8)
    expected: dict[str, int] = {"/tf": 0, "/scene": 0, "/rover/path": 0}
    with LogWriter(path, {"config": "exomars.yaml"}) as log:
        fx.register_topics(log)
        for k in range(30):
            t = 0.2 * k
            c = (0.3, 2.5) if k % 3 else (math.inf, 0.0)
            if math.isinf(c[0]):
                ang, n = np.full(6, 0.1), np.array([-math.sin(0.1), math.cos(0.1), 0.0])
            else:
                ang, n = aligned_angles(EXOMARS, c), icr_n(*c)
            pose = (0.1 * k, 0.01 * k * k, 0.05 * k)
            for tf in fx.frame_transforms(t, pose, EXOMARS_NAMES, EXOMARS, ang):
                log.write(fx.TF_TOPIC, t, tf)
                expected["/tf"] += 1
            log.write(fx.SCENE_TOPIC, t, fx.scene_update(t, EXOMARS_NAMES, EXOMARS, ang, n))
            expected["/scene"] += 1
            th.add(t, *pose)
            log.write(fx.PATH_TOPIC, t, th.message(t))
            expected["/rover/path"] += 1

    counts = dict.fromkeys(expected, 0)
    validators: dict[int, Draft202012Validator] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.topic not in fx.SCHEMAS:
                continue
            name, _ = fx.SCHEMAS[channel.topic]
            assert schema.name == name
            assert schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            if schema.id not in validators:
                stored = json.loads(schema.data)
                Draft202012Validator.check_schema(stored)
                assert stored == fx.SCHEMAS[channel.topic][1]
                validators[schema.id] = Draft202012Validator(stored)
            msg = json.loads(message.data)
            validators[schema.id].validate(msg)
            stamp = msg["timestamp"] if "timestamp" in msg else msg["entities"][0]["timestamp"]
            assert ns(stamp) == message.log_time
            counts[channel.topic] += 1
    assert counts == expected


# --------------------------------------------------------------------------- layout

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_file():
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    three_d = panels["3D!icrsync3d"]
    assert three_d["followTf"] in ("base_link", "odom")
    assert set(fx.SCHEMAS) <= set(three_d["topics"])
    assert all(three_d["topics"][t]["visible"] for t in fx.SCHEMAS)
    steering = [p["value"] for p in panels["Plot!steering"]["paths"]]
    assert steering == [f"/steering/actual.angle[{i}]" for i in range(6)]
    assert [p["value"] for p in panels["Plot!rmse"]["paths"]] == ["/sync.rmse"]
