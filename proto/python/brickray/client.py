"""The brickray client: a master connection, its datasets, and sessions that render frames.

The one place in Python that converts brickray.v1 messages (proto/master.proto)."""
from __future__ import annotations

import io
import json
import math
import os
import pathlib
import queue
import threading
from typing import Iterator, Optional, Sequence, Union

import grpc
import numpy as np
import zstandard
from PIL import Image

from ._proto import master_pb2 as pb
from ._proto import master_pb2_grpc as pbg

_TIMEOUT = 120.0  # seconds a frame or an answer may take


class BrickrayError(RuntimeError):
    """An error of the master, with its gRPC status code name (``code``) and message."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class InvalidArgument(BrickrayError, ValueError):
    """A scene, view or quality the master refused; the message names the field."""


class ResourceExhausted(BrickrayError):
    """A limit of the master (sessions, frame memory, pixels per second)."""


def _error(code: int, message: str) -> BrickrayError:
    name = next((s.name for s in grpc.StatusCode if s.value[0] == code), "UNKNOWN")
    cls = {"INVALID_ARGUMENT": InvalidArgument, "RESOURCE_EXHAUSTED": ResourceExhausted}.get(name, BrickrayError)
    return cls(name, message)


def _from_rpc(e: grpc.RpcError) -> BrickrayError:
    cls = {grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
           grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted}.get(e.code(), BrickrayError)
    return cls(e.code().name, e.details() or "")


def _vec(v: Sequence[float]) -> pb.Vec3:
    if len(v) != 3:
        raise InvalidArgument("INVALID_ARGUMENT", f"a 3-vector is needed, got {list(v)}")
    return pb.Vec3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def orbit_eye(eye: Sequence[float], look_at: Sequence[float], up: Sequence[float], i: int, n: int) -> list:
    """The eye of view i of n orbiting look_at about up: the views of `brickray render --orbit`
    (Rodrigues' rotation, the same double arithmetic as common/camera.cpp)."""
    th = 2.0 * 3.14159265358979323846 * float(i) / float(n)
    ln = math.sqrt(up[0] * up[0] + up[1] * up[1] + up[2] * up[2])
    k = [up[0] / ln, up[1] / ln, up[2] / ln]
    v = [eye[0] - look_at[0], eye[1] - look_at[1], eye[2] - look_at[2]]
    kxv = [k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]]
    kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2]
    c, s = math.cos(th), math.sin(th)
    r = [v[j] * c + kxv[j] * s + k[j] * (kv * (1.0 - c)) for j in range(3)]
    return [look_at[j] + r[j] for j in range(3)]


class Frame:
    """One frame: ``image`` as a numpy array (H×W×4 uint8 for PNG, H×W×3 for JPEG; for raw
    frames float32 H×W×4 RGBA linear, with ``depth`` and ``value`` H×W float32), and ``stats``."""

    def __init__(self, m: pb.Frame):
        self.request_id = m.request_id
        self.scene_version = m.scene_version
        self.width, self.height = m.width, m.height
        self.encoding = pb.Encoding.Name(m.encoding)
        self.encoded = m.image
        self.stats = {}
        for f in m.stats.DESCRIPTOR.fields:
            v = getattr(m.stats, f.name)
            self.stats[f.name] = v if isinstance(v, (int, float, str, bool)) else list(v)
        self.depth = None
        self.value = None
        if m.encoding == pb.RAW_ZSTD:
            n = m.width * m.height
            planes = 6 if m.has_value else 5
            raw = zstandard.ZstdDecompressor().decompress(m.image, max_output_size=n * planes * 4)
            f = np.frombuffer(raw, dtype="<f4")
            if f.size != n * planes:
                raise BrickrayError("DATA_LOSS", f"a raw frame of {m.width}x{m.height} holds {f.size} floats")
            self.image = f[: 4 * n].reshape(m.height, m.width, 4)
            self.depth = f[4 * n: 5 * n].reshape(m.height, m.width)
            if m.has_value:
                self.value = f[5 * n:].reshape(m.height, m.width)
        else:
            self.image = np.asarray(Image.open(io.BytesIO(m.image)))

    def save(self, path: Union[str, os.PathLike]) -> None:
        """Writes the encoded PNG or JPEG bytes as they came (raw frames: a .npz of the planes)."""
        if self.encoding == "RAW_ZSTD":
            np.savez(path, rgba=self.image, depth=self.depth, **({"value": self.value} if self.value is not None else {}))
        else:
            pathlib.Path(path).write_bytes(self.encoded)


class Session:
    """A session with the master (one Connect stream): the scene lives on the master, changed by
    merge patches and typed view changes; each render() asks for one frame of the current scene."""

    def __init__(self, client: "Client", scene: dict, dataset: str, encoding: str, jpeg_quality: int):
        self._client = client
        self._scene = json.loads(json.dumps(scene))
        self._requests: "queue.Queue" = queue.Queue()
        self._acks: "queue.Queue" = queue.Queue()
        self._frames: "queue.Queue" = queue.Queue()
        self._next = 0
        self._closed = False
        self._stream = client._stub.Connect(self._outgoing(), metadata=client._metadata)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._ask(pb.ClientMessage(scene=pb.SceneUpdate(dataset=dataset, patch=json.dumps(self._scene))))
        self.set_quality(encoding, jpeg_quality)

    # The stream: requests from a queue, replies read by a thread into acks and frames.
    def _outgoing(self):
        while True:
            m = self._requests.get()
            if m is None:
                return
            yield m

    def _read(self):
        end = None
        try:
            for m in self._stream:
                if m.HasField("ack") or (m.HasField("error") and not m.error.frame):
                    self._acks.put(m)
                else:
                    self._frames.put(m)
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.CANCELLED:
                end = _from_rpc(e)
        end = end or BrickrayError("UNAVAILABLE", "the master ended the session")
        self._acks.put(end)
        self._frames.put(end)

    def _ask(self, m: pb.ClientMessage) -> int:
        if self._closed:
            raise BrickrayError("CANCELLED", "the session is closed")
        self._requests.put(m)
        a = self._acks.get(timeout=_TIMEOUT)
        if isinstance(a, BrickrayError):
            self._acks.put(a)
            raise a
        if a.HasField("error"):
            raise _error(a.error.code, a.error.message)
        return a.ack.scene_version

    # Changes of the scene.
    def patch(self, patch: dict) -> int:
        """Applies a JSON merge patch (RFC 7386) of the scene file format; returns the new scene
        version. Raises InvalidArgument naming the field when the master refuses it."""
        v = self._ask(pb.ClientMessage(scene=pb.SceneUpdate(patch=json.dumps(patch))))
        _merge(self._scene, patch)
        return v

    def set_view(self, eye=None, look_at=None, up=None, fovy=None, height=None) -> int:
        """Moves the camera (unset arguments keep their value)."""
        u = pb.ViewUpdate()
        cam = self._scene.setdefault("camera", {})
        for name, value, field in (("eye", eye, "eye"), ("lookAt", look_at, "look_at"), ("up", up, "up")):
            if value is not None:
                getattr(u, field).CopyFrom(_vec(value))
        if fovy is not None:
            u.fovy = float(fovy)
        if height is not None:
            u.height = float(height)
        v = self._ask(pb.ClientMessage(view=u))
        for name, value in (("eye", eye), ("lookAt", look_at), ("up", up), ("fovy", fovy), ("height", height)):
            if value is not None:
                cam[name] = list(value) if isinstance(value, (list, tuple, np.ndarray)) else value
        return v

    def set_timestep(self, t: int) -> int:
        v = self._ask(pb.ClientMessage(view=pb.ViewUpdate(timestep=int(t))))
        self._scene.setdefault("volume", {})["timestep"] = int(t)
        return v

    def set_quality(self, encoding: str = "png", jpeg_quality: int = 90) -> None:
        """Frame encoding: "png" (8-bit sRGB), "jpeg" or "raw" (float RGBA, depth, value)."""
        enc = {"png": pb.PNG, "jpeg": pb.JPEG, "raw": pb.RAW_ZSTD}.get(encoding)
        if enc is None:
            raise InvalidArgument("INVALID_ARGUMENT", f"encoding '{encoding}': expected png, jpeg or raw")
        self._ask(pb.ClientMessage(quality=pb.Quality(encoding=enc, jpeg_quality=int(jpeg_quality))))

    @property
    def scene(self) -> dict:
        """The scene as this session last set it (a copy)."""
        return json.loads(json.dumps(self._scene))

    # Frames.
    def render(self) -> Frame:
        """The frame of the current scene (progressive frames: the exact one)."""
        self._next += 1
        rid = self._next
        self._requests.put(pb.ClientMessage(frame=pb.FrameRequest(request_id=rid)))
        while True:
            m = self._frames.get(timeout=_TIMEOUT)
            if isinstance(m, BrickrayError):
                self._frames.put(m)
                raise m
            if m.HasField("error"):
                if m.error.request_id == rid:
                    raise _error(m.error.code, m.error.message)
                continue
            if m.frame.request_id == rid and not m.frame.refining and not m.frame.superseded:
                return Frame(m.frame)

    def orbit(self, n: int) -> Iterator[Frame]:
        """n frames orbiting the camera's lookAt about its up axis (the views of
        `brickray render --orbit n`); the camera is left where it was."""
        cam = self.scene["camera"]
        eye, look_at, up = cam["eye"], cam["lookAt"], cam["up"]
        try:
            for i in range(n):
                self.set_view(eye=orbit_eye(eye, look_at, up, i, n))
                yield self.render()
        finally:
            self.set_view(eye=eye)

    def timesteps(self, a: int, b: int, step: int = 1) -> Iterator[Frame]:
        """Frames of time steps a, a + step, … below b."""
        for t in range(a, b, step):
            self.set_timestep(t)
            yield self.render()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._requests.put(None)
            self._stream.cancel()
            self._reader.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _merge(target: dict, patch: dict) -> None:
    for k, v in patch.items():
        if v is None:
            target.pop(k, None)
        elif isinstance(v, dict) and isinstance(target.get(k), dict):
            _merge(target[k], v)
        else:
            target[k] = json.loads(json.dumps(v))


class Client:
    """A connection to a brickray master (its client port)."""

    def __init__(self, address: str, token: Optional[str] = None, tls_ca: Optional[str] = None,
                 timeout: float = 10.0):
        self.address = address
        options = [("grpc.enable_http_proxy", 0), ("grpc.max_receive_message_length", 64 << 20),
                   ("grpc.max_send_message_length", 64 << 20)]
        if tls_ca:
            creds = grpc.ssl_channel_credentials(root_certificates=pathlib.Path(tls_ca).read_bytes())
            self._channel = grpc.secure_channel(address, creds, options=options)
        else:
            self._channel = grpc.insecure_channel(address, options=options)
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise BrickrayError("UNAVAILABLE", f"cannot reach the master at {address} within {timeout} s"
                                + ("" if tls_ca else " (is it running? a master that uses TLS needs tls_ca)")) from None
        self._stub = pbg.MasterStub(self._channel)
        self._metadata = [("authorization", f"Bearer {token}")] if token else []

    def datasets(self) -> list:
        """The master's datasets: dicts with name, dims, timesteps, type and bounds (the world box
        of the voxel centres, [[x0, y0, z0], [x1, y1, z1]])."""
        try:
            r = self._stub.ListDatasets(pb.ListDatasetsRequest(), metadata=self._metadata, timeout=_TIMEOUT)
        except grpc.RpcError as e:
            raise _from_rpc(e) from None
        return [{"name": d.name, "dims": list(d.dims), "timesteps": d.timesteps, "type": d.type,
                 "bounds": [list(d.world_min), list(d.world_max)]} for d in r.datasets]

    def session(self, scene: Union[dict, str, os.PathLike], dataset: Optional[str] = None, encoding: str = "png",
                jpeg_quality: int = 90) -> Session:
        """A session on `scene` (a dict in the scene file format, or the path of a scene file).
        The dataset is `dataset`, else the master's only one, else the one named like the
        scene's volume.path."""
        if not isinstance(scene, dict):
            scene = json.loads(pathlib.Path(scene).read_text())
        if dataset is None:
            names = [d["name"] for d in self.datasets()]
            stem = pathlib.Path(scene.get("volume", {}).get("path", "")).name
            for ext in (".zarr", ".gz", ".nii", ".nhdr", ".nrrd", ".raw"):
                if stem.endswith(ext):
                    stem = stem[: -len(ext)]
            dataset = names[0] if len(names) == 1 else (stem if stem in names else "")
        return Session(self, scene, dataset, encoding, jpeg_quality)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def connect(address: str, token: Optional[str] = None, tls_ca: Optional[str] = None, timeout: float = 10.0) -> Client:
    """Connects to the master at host:port. ``token``: its client token (default
    $BRICKRAY_TOKEN; `brickray cluster up` writes it to RUN/token); ``tls_ca``: the CA file of a
    master that uses TLS."""
    if token is None:
        token = os.environ.get("BRICKRAY_TOKEN") or None
    return Client(address, token=token, tls_ca=tls_ca, timeout=timeout)
