"""A session in a Jupyter notebook, interactively (jupyter_rfb, the remote frame buffer widget):
drag to orbit about the camera's lookAt, shift-drag (or the right button) to pan, the wheel to
zoom. Each draw is one frame of the session; jupyter_rfb sends it to the page (JPEG while the
view moves, lossless when it rests).

    from brickray.jupyter import Viewer
    Viewer(session)          # the last expression of a cell: the widget
"""
import numpy as np

try:
    from jupyter_rfb import RemoteFrameBuffer
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError("brickray.jupyter needs jupyter_rfb: pip install 'brickray[jupyter]'") from e


def _rotate(v, k, angle):
    """v rotated by `angle` about the unit axis k (Rodrigues)."""
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(k, v) * s + k * np.dot(k, v) * (1 - c)


class Viewer(RemoteFrameBuffer):
    """A widget showing `session`'s frames; mouse events move the session's camera."""

    def __init__(self, session, **kwargs):
        super().__init__(**kwargs)
        self.session = session
        cam = session.scene["camera"]
        self.eye = np.array(cam["eye"], dtype=float)
        self.look_at = np.array(cam["lookAt"], dtype=float)
        self.up = np.array(cam.get("up", [0, 0, 1]), dtype=float)
        self.fovy = float(cam.get("fovy", 30))
        self.height_px = session.scene.get("image", {}).get("height", 480)
        self._drag = None
        self.frames = 0

    # Camera moves, as the browser viewer makes them (master/web/viewer.js).
    def orbit(self, dx, dy):
        up = self.up / np.linalg.norm(self.up)
        v = _rotate(self.eye - self.look_at, up, -dx * 0.01)
        right = np.cross(-v, up)
        right /= np.linalg.norm(right)
        v2 = _rotate(v, right, -dy * 0.01)
        if abs(np.dot(v2 / np.linalg.norm(v2), up)) < 0.995:
            v = v2
        self.eye = self.look_at + v

    def pan(self, dx, dy):
        f = self.look_at - self.eye
        dist = np.linalg.norm(f)
        f /= dist
        r = np.cross(f, self.up)
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        scale = 2 * dist * np.tan(np.radians(self.fovy) / 2) / self.height_px
        move = r * (-dx * scale) + u * (dy * scale)
        self.eye, self.look_at = self.eye + move, self.look_at + move

    def zoom(self, factor):
        self.eye = self.look_at + (self.eye - self.look_at) * factor

    def _moved(self):
        self.session.set_view(eye=self.eye.tolist(), look_at=self.look_at.tolist())
        self.request_draw()

    def handle_event(self, event):
        kind = event.get("event_type")
        if kind == "pointer_down":
            pan = "Shift" in event.get("modifiers", ()) or event.get("button") == 2
            self._drag = (event["x"], event["y"], pan)
        elif kind == "pointer_move" and self._drag:
            x0, y0, pan = self._drag
            dx, dy = event["x"] - x0, event["y"] - y0
            self._drag = (event["x"], event["y"], pan)
            (self.pan if pan else self.orbit)(dx, dy)
            self._moved()
        elif kind == "pointer_up":
            self._drag = None
        elif kind == "wheel":
            self.zoom(float(np.exp(np.clip(event.get("dy", 0) * 0.001, -1, 1))))
            self._moved()

    def get_frame(self):
        """The session's frame now (H×W×4 or H×W×3 uint8), as jupyter_rfb asks for it."""
        f = self.session.render()
        self.frames += 1
        return np.ascontiguousarray(f.image)
