"""The inference protocol: msgpack messages with numpy arrays, over WebSocket binary frames.

It follows openpi's policy-server convention so that a model can be served from another
environment or a GPU machine with the same client code:

* On connect the server sends one message, its **metadata** (``protocol``, ``protocol_version``,
  ``policy``, ``action_dim``, ``chunk_size``, ``max_message_bytes``).
* Each **request** is one observation map (see :func:`check_observation`); each **reply** is
  ``{"actions": (H, 8) float, "server_timing": {"infer_ms": ...}, ...}``.
* A request that cannot be served is answered with a **text frame** holding the one-line error
  message, as openpi's server does (its client raises ``RuntimeError`` with it); unlike openpi's,
  the s2r server keeps the connection open. Version 1 of this protocol answered with a binary
  ``{"error": "..."}`` map instead; :func:`check_reply` still reads one.
* A **control** message ``{"__ctrl__": "reset", "context": {...} | None}`` forwards
  :meth:`~s2r_cli.policy.base.Policy.reset`; the reply is ``{"__ack__": "reset"}``. openpi
  clients never send it, so they remain compatible (the server then starts episodes by itself,
  see :mod:`s2r_cli.policy.server`).
* With an API key, the server accepts only WebSocket handshakes carrying openpi's header
  ``Authorization: Api-Key <key>`` (:data:`AUTH_HEADER`, :func:`auth_header_value`).

Arrays are encoded as openpi's ``msgpack_numpy`` does: a map ``{b"__ndarray__": True, b"data":
raw bytes (C order), b"dtype": dtype.str, b"shape": [...]}``; numpy scalars as
``{b"__npgeneric__": True, b"data": item, b"dtype": ...}``. Only plain numeric, boolean and string
dtypes are accepted in either direction: object, structured (void), complex and datetime arrays
are refused, and nothing is ever pickled. Decoding checks that the byte count matches the shape
and dtype before building an array.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.errors import PolicyError, choices

PROTOCOL_NAME = "s2r-policy"
PROTOCOL_VERSION = 2  # 2: errors as text frames, API key

#: Default limit for one message, either direction. A 1000x1000 RGB frame is 3 MB.
DEFAULT_MAX_MESSAGE_BYTES = 32 * 1024 * 1024

ACTION_DIM = 8

IMAGE_KEY = "observation/image"
IMAGES_PREFIX = "observation/images/"
STATE_KEY = "observation/state"
JOINTS_KEY = "observation/joints"
PROMPT_KEY = "prompt"
#: Ground-truth object poses ``(7,)`` per object name: privileged, only ``sim``/``lab`` fill them
#: (the ``scripted`` policy needs them; a learned policy ignores them).
OBJECT_POSES_PREFIX = "observation/object_poses/"

STATE_DIM = 8  # measured TCP pose (x, y, z, qx, qy, qz, qw) + measured gripper width (m)
JOINTS_DIM = 7

AUTH_HEADER = "Authorization"
AUTH_SCHEME = "Api-Key"
#: The environment variable holding the API key, for ``s2r serve-policy`` and the ws:// client.
API_KEY_ENV = "S2R_API_KEY"

CTRL_KEY = "__ctrl__"
ACK_KEY = "__ack__"
CTRL_RESET = "reset"

_ALLOWED_KINDS = frozenset("biufSU")  # bool, int, uint, float, bytes, unicode
_MAX_NDIM = 32

VALID_OBSERVATION_KEYS = (
    IMAGE_KEY,
    IMAGES_PREFIX + "<name>",
    STATE_KEY,
    JOINTS_KEY,
    PROMPT_KEY,
    OBJECT_POSES_PREFIX + "<name>",
)


class ProtocolError(PolicyError):
    """A message is not valid msgpack, too large, or does not follow the request/reply schema."""


class RemotePolicyError(PolicyError):
    """The policy server answered a request with an error (it received it and refused it)."""


# --- encoding ---------------------------------------------------------------------------------


def _check_dtype(dtype: np.dtype[Any], what: str) -> None:
    if dtype.kind not in _ALLOWED_KINDS:
        raise ProtocolError(
            f"{what}: dtype {dtype.str!r} (kind {dtype.kind!r}) is not allowed; expected a "
            "numeric, boolean or string dtype (object, structured, complex and datetime are refused)"
        )


def _encode(obj: object) -> object:
    if isinstance(obj, np.ndarray):
        _check_dtype(obj.dtype, "array")
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(order="C"),
            b"dtype": obj.dtype.str,
            b"shape": list(obj.shape),
        }
    if isinstance(obj, np.generic):
        _check_dtype(obj.dtype, "numpy scalar")
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _parse_dtype(raw: object) -> np.dtype[Any]:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    if not isinstance(raw, str):
        raise ProtocolError(f"array dtype must be a string, got {type(raw).__name__}")
    try:
        dtype = np.dtype(raw)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"array dtype {raw!r} is not a numpy dtype") from exc
    _check_dtype(dtype, "array")
    return dtype


def _decode(obj: dict[Any, Any]) -> object:
    if b"__ndarray__" in obj:
        dtype = _parse_dtype(obj.get(b"dtype"))
        shape = obj.get(b"shape")
        data = obj.get(b"data")
        if not isinstance(shape, list | tuple) or len(shape) > _MAX_NDIM:
            raise ProtocolError(
                f"array shape must be a list of at most {_MAX_NDIM} ints, got {shape!r}"
            )
        if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
            raise ProtocolError(f"array shape must hold non-negative ints, got {shape!r}")
        if not isinstance(data, bytes):
            raise ProtocolError(f"array data must be bytes, got {type(data).__name__}")
        expected = math.prod(shape) * dtype.itemsize
        if len(data) != expected:
            raise ProtocolError(
                f"array of shape {tuple(shape)} and dtype {dtype.str} needs {expected} bytes, got {len(data)}"
            )
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if b"__npgeneric__" in obj:
        dtype = _parse_dtype(obj.get(b"dtype"))
        try:
            return dtype.type(obj.get(b"data"))
        except (TypeError, ValueError, OverflowError) as exc:
            raise ProtocolError(f"numpy scalar of dtype {dtype.str} has a bad value") from exc
    return obj


def pack(obj: object) -> bytes:
    """Encode ``obj`` (maps, lists, str, numbers, numpy arrays and scalars) as msgpack bytes."""
    try:
        return msgpack.packb(obj, default=_encode, use_bin_type=True)
    except ProtocolError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(f"cannot encode message: {exc}") from exc


def unpack(data: bytes, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> Any:
    """Decode msgpack bytes produced by :func:`pack` (or openpi's ``msgpack_numpy``).

    Arrays come back read-only (they share the message buffer); copy before writing.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"expected a binary message, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise ProtocolError(f"message of {len(data)} bytes exceeds the limit of {max_bytes} bytes")
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types on corrupt input
        raise ProtocolError(f"message is not valid msgpack: {type(exc).__name__}: {exc}") from exc


# --- request schema ---------------------------------------------------------------------------


def _float_vector(obj: Mapping[str, Any], key: str, dim: int) -> NDArray[np.float64]:
    if key not in obj:
        raise ProtocolError(f"observation: missing {key!r} ({dim},) float array")
    arr = obj[key]
    if not isinstance(arr, np.ndarray) or arr.dtype.kind != "f" or arr.shape != (dim,):
        raise ProtocolError(
            f"observation {key!r}: expected a ({dim},) float array, got {_describe(arr)}"
        )
    if not np.all(np.isfinite(arr)):
        raise ProtocolError(f"observation {key!r}: contains NaN or inf")
    return arr.astype(np.float64)


def _image(key: str, arr: object) -> NDArray[np.uint8]:
    if (
        not isinstance(arr, np.ndarray)
        or arr.dtype != np.uint8
        or arr.ndim != 3
        or arr.shape[2] != 3
        or arr.shape[0] < 1
        or arr.shape[1] < 1
    ):
        raise ProtocolError(
            f"observation {key!r}: expected an (H, W, 3) uint8 RGB image, got {_describe(arr)}"
        )
    return arr


def _describe(obj: object) -> str:
    if isinstance(obj, np.ndarray):
        return f"array of shape {obj.shape} and dtype {obj.dtype}"
    return type(obj).__name__


def check_observation(obs: object) -> dict[str, Any]:
    """Validate one request and return it as a new dict of checked values.

    Keys: ``observation/image`` ``(H, W, 3)`` uint8 (the main camera, required), optional further
    cameras ``observation/images/<name>`` (same form), ``observation/state`` ``(8,)`` float (TCP
    pose ``x, y, z, qx, qy, qz, qw`` in the base frame + gripper width in m, the same state as
    ``s2r export-lerobot``'s ``observation.state``), ``observation/joints`` ``(7,)``
    float (rad), ``prompt`` (the instruction, non-empty str), optional privileged
    ``observation/object_poses/<name>`` ``(7,)`` float. Float vectors come back as float64.
    Raises :class:`ProtocolError` naming the key and what was expected.
    """
    if not isinstance(obs, Mapping):
        raise ProtocolError(f"request: expected a map of observation keys, got {_describe(obs)}")
    out: dict[str, Any] = {}
    for key, value in obs.items():
        if not isinstance(key, str):
            raise ProtocolError(f"observation: keys must be strings, got {key!r}")
        if key == IMAGE_KEY or (key.startswith(IMAGES_PREFIX) and len(key) > len(IMAGES_PREFIX)):
            out[key] = _image(key, value)
        elif key.startswith(OBJECT_POSES_PREFIX) and len(key) > len(OBJECT_POSES_PREFIX):
            out[key] = _float_vector(obs, key, 7)
        elif key not in (STATE_KEY, JOINTS_KEY, PROMPT_KEY):
            raise ProtocolError(
                f"observation: unknown key {key!r}; valid keys are {choices(VALID_OBSERVATION_KEYS)}"
            )
    if IMAGE_KEY not in out:
        raise ProtocolError(f"observation: missing {IMAGE_KEY!r} (H, W, 3) uint8 image")
    out[STATE_KEY] = _float_vector(obs, STATE_KEY, STATE_DIM)
    out[JOINTS_KEY] = _float_vector(obs, JOINTS_KEY, JOINTS_DIM)
    prompt = obs.get(PROMPT_KEY)
    if not isinstance(prompt, str) or not prompt.strip():
        raise ProtocolError(
            f"observation {PROMPT_KEY!r}: expected a non-empty instruction string, got {prompt!r}"
        )
    out[PROMPT_KEY] = prompt
    return out


def make_observation(
    image: NDArray[np.uint8],
    T_base_tcp: ArrayLike,
    gripper_width_m: float,
    q_rad: ArrayLike,
    prompt: str,
    *,
    images: Mapping[str, NDArray[np.uint8]] | None = None,
    object_poses: Mapping[str, ArrayLike] | None = None,
) -> dict[str, Any]:
    """Build a checked request from the robot's measured state (what ``evaluate`` sends).

    ``gripper_width_m`` (the measured finger opening) is the 8th state entry, as in the
    ``observation.state`` that ``s2r export-lerobot`` writes for training.
    """
    obs: dict[str, Any] = {
        IMAGE_KEY: image,
        STATE_KEY: np.concatenate(
            [np.asarray(T_base_tcp, dtype=np.float64), [float(gripper_width_m)]]
        ),
        JOINTS_KEY: np.asarray(q_rad, dtype=np.float64),
        PROMPT_KEY: prompt,
    }
    for name, img in (images or {}).items():
        obs[IMAGES_PREFIX + name] = img
    for name, pose in (object_poses or {}).items():
        obs[OBJECT_POSES_PREFIX + name] = np.asarray(pose, dtype=np.float64)
    return check_observation(obs)


def object_poses_of(obs: Mapping[str, Any]) -> dict[str, NDArray[np.float64]]:
    """The privileged object poses of a (checked) observation, by object name; may be empty."""
    n = len(OBJECT_POSES_PREFIX)
    return {
        k[n:]: np.asarray(v, dtype=np.float64)
        for k, v in obs.items()
        if k.startswith(OBJECT_POSES_PREFIX)
    }


def is_control(msg: object) -> bool:
    """Whether ``msg`` is a control message (``{"__ctrl__": ...}``) rather than an observation."""
    return isinstance(msg, Mapping) and CTRL_KEY in msg


# --- reply schema -----------------------------------------------------------------------------


def check_actions(
    actions: object, action_dim: int = ACTION_DIM, what: str = "reply"
) -> NDArray[np.float64]:
    """An ``(H, action_dim)`` float array with ``H >= 1``, as float64.

    Only form is checked here; the action semantics (finite values, unit rotation deltas, gripper
    in {0, 1}) are :func:`s2r_cli.geometry.chunks.check_chunk`'s job, so that an invalid chunk is
    reported (and recorded) with the exact action and field at fault.
    """
    if (
        not isinstance(actions, np.ndarray)
        or actions.dtype.kind != "f"
        or actions.ndim != 2
        or actions.shape[0] < 1
        or actions.shape[1] != action_dim
    ):
        raise ProtocolError(
            f"{what} 'actions': expected an (H, {action_dim}) float array, got {_describe(actions)}"
        )
    return actions.astype(np.float64)


def check_reply(
    reply: object, action_dim: int = ACTION_DIM, source: str = "policy"
) -> NDArray[np.float64]:
    """The action chunk of a reply; a version-1 ``{"error": ...}`` reply raises
    :class:`RemotePolicyError`."""
    if not isinstance(reply, Mapping):
        raise ProtocolError(f"{source}: expected a reply map, got {_describe(reply)}")
    if "error" in reply:  # a protocol-version-1 server's error reply
        raise RemotePolicyError(f"{source}: {reply['error']}")
    if "actions" not in reply:
        raise ProtocolError(f"{source}: reply has no 'actions' (keys: {sorted(map(str, reply))})")
    return check_actions(reply["actions"], action_dim, f"{source} reply")


def error_text(message: str) -> str:
    """The text frame answering a request that could not be served: the message on one line."""
    return " ".join(message.split()) or "request refused"


def auth_header_value(api_key: str) -> str:
    """The value of the :data:`AUTH_HEADER` header that carries ``api_key`` (openpi's form)."""
    return f"{AUTH_SCHEME} {api_key}"


def check_api_key(api_key: str, what: str = "API key") -> str:
    """``api_key`` if it can travel in an HTTP header: 1 to 256 printable ASCII characters, no
    spaces. The message never contains the key itself."""
    if not 1 <= len(api_key) <= 256 or not all(33 <= ord(c) <= 126 for c in api_key):
        raise PolicyError(
            f"{what}: expected 1 to 256 printable ASCII characters without spaces, got "
            f"{len(api_key)} characters that are not (the key itself is not shown)"
        )
    return api_key
