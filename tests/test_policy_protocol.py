"""The inference protocol: msgpack + numpy encoding and the request/reply schemas."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from s2r_cli.errors import PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.protocol import ProtocolError, RemotePolicyError
from s2r_cli.tasks import ALL_TASKS, Task


def _obs(**overrides: object) -> dict[str, object]:
    obs: dict[str, object] = {
        "observation/image": np.zeros((4, 5, 3), np.uint8),
        "observation/state": np.array([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0, 0.0]),
        "observation/joints": np.zeros(7),
        "prompt": "push the red cube to the left",
    }
    obs.update(overrides)
    return obs


@pytest.mark.parametrize(
    "value",
    [
        np.arange(24, dtype=np.uint8).reshape(2, 4, 3),
        np.linspace(0, 1, 8, dtype=np.float32),
        np.linspace(0, 1, 16).reshape(2, 8),
        np.array([1, -2, 3], dtype=np.int64),
        np.array([True, False]),
        np.array(3.5),  # 0-d
        np.zeros((0, 8)),  # empty
        np.arange(6, dtype=">f8"),  # big-endian
        np.array(["a", "bc"]),
    ],
    ids=lambda v: f"{v.dtype.str}{v.shape}",
)
def test_array_round_trip_keeps_dtype_shape_values(value: np.ndarray) -> None:
    out = protocol.unpack(protocol.pack({"x": value}))["x"]
    assert isinstance(out, np.ndarray)
    assert out.dtype == value.dtype
    assert out.shape == value.shape
    np.testing.assert_array_equal(out, value)


def test_non_contiguous_array_is_sent_in_c_order() -> None:
    base = np.arange(12.0).reshape(3, 4)
    view = base.T  # Fortran-ordered view
    out = protocol.unpack(protocol.pack(view))
    np.testing.assert_array_equal(out, view)


def test_nested_structures_and_numpy_scalars_round_trip() -> None:
    msg = {"a": [1, 2.5, "s", None], "b": {"c": np.float32(1.5), "d": np.int64(-3)}, "e": b"raw"}
    out = protocol.unpack(protocol.pack(msg))
    assert out["a"] == [1, 2.5, "s", None]
    assert out["b"]["c"] == np.float32(1.5) and isinstance(out["b"]["c"], np.float32)
    assert out["b"]["d"] == -3 and isinstance(out["b"]["d"], np.int64)
    assert out["e"] == b"raw"


def test_decodes_openpi_msgpack_numpy_encoding() -> None:
    """A message encoded the way openpi_client.msgpack_numpy does (shape as a tuple)."""

    def openpi_pack_array(obj: object) -> object:
        assert isinstance(obj, np.ndarray)
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }

    img = np.random.default_rng(0).integers(0, 255, (6, 7, 3), dtype=np.uint8)
    data = msgpack.packb({"observation/image": img}, default=openpi_pack_array)
    np.testing.assert_array_equal(protocol.unpack(data)["observation/image"], img)


@pytest.mark.parametrize(
    "value",
    [
        np.array([object()], dtype=object),
        np.zeros(2, dtype=[("a", "f8")]),
        np.zeros(2, np.complex128),
    ],
)
def test_pack_refuses_object_structured_complex(value: np.ndarray) -> None:
    with pytest.raises(ProtocolError, match="not allowed"):
        protocol.pack({"x": value})


def test_pack_refuses_arbitrary_objects() -> None:
    with pytest.raises(ProtocolError, match="cannot encode"):
        protocol.pack({"x": object()})


def _raw_array(dtype: str, shape: list[int], data: bytes) -> bytes:
    return msgpack.packb({b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape})


def test_unpack_refuses_object_dtype_without_unpickling() -> None:
    with pytest.raises(ProtocolError, match="not allowed"):
        protocol.unpack(_raw_array("|O", [1], b"\x00" * 8))


def test_unpack_refuses_byte_count_mismatch() -> None:
    with pytest.raises(ProtocolError, match="needs 64 bytes, got 8"):
        protocol.unpack(_raw_array("<f8", [8], b"\x00" * 8))


@pytest.mark.parametrize("shape", [[-1], ["a"], "3", [True]])
def test_unpack_refuses_bad_shapes(shape: object) -> None:
    with pytest.raises(ProtocolError, match="shape"):
        protocol.unpack(
            msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "<f8", b"shape": shape})
        )


def test_unpack_refuses_unknown_dtype_string() -> None:
    with pytest.raises(ProtocolError, match="not a numpy dtype"):
        protocol.unpack(_raw_array("not-a-dtype", [1], b"\x00"))


def test_unpack_refuses_garbage_and_oversize() -> None:
    with pytest.raises(ProtocolError, match="not valid msgpack"):
        protocol.unpack(b"\xc1\xc1\xc1")
    with pytest.raises(ProtocolError, match="exceeds the limit of 10 bytes"):
        protocol.unpack(protocol.pack({"x": "y" * 20}), max_bytes=10)


def test_check_observation_accepts_full_request_and_extra_cameras() -> None:
    obs = _obs(
        **{
            "observation/images/wrist": np.ones((2, 2, 3), np.uint8),
            "observation/object_poses/red_cube": np.array([0.5, 0.1, 0.02, 0, 0, 0, 1.0]),
            "observation/state": np.ones(8, np.float32),
        }
    )
    out = protocol.check_observation(protocol.unpack(protocol.pack(obs)))
    assert out["observation/state"].dtype == np.float64
    assert set(out) == set(obs)
    assert set(protocol.object_poses_of(out)) == {"red_cube"}


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"observation/image": np.zeros((4, 5, 3), np.float32)}, "uint8 RGB image"),
        ({"observation/image": np.zeros((4, 5), np.uint8)}, "uint8 RGB image"),
        ({"observation/state": np.zeros(7)}, r"\(8,\) float"),
        ({"observation/state": np.zeros(8, np.int64)}, r"\(8,\) float"),
        ({"observation/state": np.full(8, np.nan)}, "NaN"),
        ({"observation/joints": [0.0] * 7}, r"\(7,\) float"),
        ({"prompt": ""}, "non-empty instruction"),
        ({"prompt": 3}, "non-empty instruction"),
        (
            {"observation/wrist_image": np.zeros((4, 5, 3), np.uint8)},
            "unknown key 'observation/wrist_image'",
        ),
    ],
)
def test_check_observation_names_the_bad_key(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        protocol.check_observation(_obs(**overrides))


def test_check_observation_requires_each_key() -> None:
    for key in ("observation/image", "observation/state", "observation/joints", "prompt"):
        obs = _obs()
        del obs[key]
        with pytest.raises(ProtocolError, match=key):
            protocol.check_observation(obs)


def test_make_observation_builds_state_from_pose_and_gripper() -> None:
    obs = protocol.make_observation(
        np.zeros((3, 3, 3), np.uint8),
        [0.4, 0.0, 0.2, 0, 0, 0, 1],
        1.0,
        np.zeros(7),
        "push",
        object_poses={"blue_cube": np.zeros(7)},
    )
    np.testing.assert_array_equal(obs["observation/state"], [0.4, 0.0, 0.2, 0, 0, 0, 1, 1.0])
    assert "observation/object_poses/blue_cube" in obs


def test_check_reply() -> None:
    actions = np.zeros((8, 8), np.float32)
    out = protocol.check_reply({"actions": actions, "server_timing": {"infer_ms": 1.0}})
    assert out.shape == (8, 8) and out.dtype == np.float64
    with pytest.raises(RemotePolicyError, match="srv: boom"):  # a version-1 server's error
        protocol.check_reply({"error": "boom"}, source="srv")
    with pytest.raises(ProtocolError, match=r"\(H, 8\) float"):
        protocol.check_reply({"actions": np.zeros((8, 7))})
    with pytest.raises(ProtocolError, match="no 'actions'"):
        protocol.check_reply({"chunk": actions})


def test_error_text_is_one_line() -> None:
    assert protocol.error_text("bad\n  thing\t here ") == "bad thing here"
    assert protocol.error_text("  ") == "request refused"
    assert issubclass(RemotePolicyError, PolicyError)


def test_api_key_header_and_check() -> None:
    assert protocol.auth_header_value("abc") == "Api-Key abc"  # openpi's form
    assert protocol.check_api_key("A-b_c.1~!") == "A-b_c.1~!"
    for bad in ("", "a b", "ключ", "x" * 257):
        with pytest.raises(PolicyError, match="printable ASCII") as info:
            protocol.check_api_key(bad, "--api-key")
        assert str(info.value).startswith("--api-key: ")
        assert not bad or bad not in str(info.value)


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
def test_every_instruction_maps_back_to_its_task(task: Task) -> None:
    context = EpisodeContext.from_prompt(task.instruction)
    assert context == EpisodeContext(task.name, task.instruction, None)
    assert EpisodeContext.from_prompt(f"  {task.instruction.upper()}. ") == context
    assert EpisodeContext.from_prompt(task.name) == context


def test_unknown_prompt_lists_the_instructions() -> None:
    with pytest.raises(PolicyError, match="prompt 'push the green cube' names no task") as info:
        EpisodeContext.from_prompt("push the green cube")
    for task in ALL_TASKS:
        assert repr(task.instruction) in str(info.value)
