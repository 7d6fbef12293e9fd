"""brickray for Python: connect to a brickray master, open sessions, get frames as numpy arrays.

    import brickray
    client = brickray.connect("127.0.0.1:7000", token=open("RUN/token").read().strip())
    with client.session("scene.json") as s:
        frame = s.render()          # frame.image: H x W x 4 uint8 (PNG)
        s.patch({"render": {"mode": "mip"}})
        for f in s.orbit(36): ...
"""
from .client import BrickrayError, Client, Frame, InvalidArgument, ResourceExhausted, Session, connect, orbit_eye

__all__ = ["connect", "Client", "Session", "Frame", "BrickrayError", "InvalidArgument", "ResourceExhausted",
           "orbit_eye"]
__version__ = "0.1.0"
