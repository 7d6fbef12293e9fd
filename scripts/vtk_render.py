#!/usr/bin/python3
"""Renders a brickray scene (DVR or MIP) with VTK's vtkFixedPointVolumeRayCastMapper, offscreen,
and times it: the reference CPU volume ray caster that scripts/bench_vs_vtk.sh compares
brickray with.

  /usr/bin/python3 scripts/vtk_render.py SCENE.json --orbit 36 --threads 1 -o OUTDIR \
      [--tf TF.json] [--step S] [--linear] [--brickray PATH] [--no-png]

Writes OUTDIR/frame_000.png ... (8-bit sRGB RGB, exactly image.width x image.height) and prints
one line `frame I MS` per frame (milliseconds of renWin.Render() for that frame; one warm-up
render of frame 0 comes first and is not timed) and a final `median MS`. Lines starting with
`#` describe the set-up (render window class, display, transfer function source, sampling).

Matching brickray's conventions, so that the images are comparable:
- world space: voxel (i, j, k) at origin + (i·sx, j·sy, k·sz), trilinear interpolation;
- perspective camera eye/lookAt/up/fovy (vertical, degrees) -> vtkCamera; orthographic
  camera.height -> parallel projection with scale height/2;
- orbit of N frames: eye_i = lookAt + Rot(normalized up, 2π·i/N)·(eye − lookAt);
- transfer function from `brickray tf SCENE` (or --tf FILE: the same JSON), colours in linear
  RGB. brickray interpolates colours in linear RGB; VTK interpolates whatever it is given and
  composites display values, so the function is resampled here at 1024 values over the span of
  its points in linear RGB and each sample converted to sRGB; the opacity points are given as
  they are, with SetScalarOpacityUnitDistance(opacityUnitDistance). Without `brickray tf` (or
  when it fails) a fallback for the embryo DVR scene is used: viridis over [20, 160], opacity
  [[30,0],[60,0.05],[100,0.2],[160,0.6]], unit distance 1.
- render.mode "dvr" -> composite; "mip" -> maximum intensity with opacity 1 everywhere (colour
  of the maximum value); shading off; sample distance render.<mode>.step (voxels, default 0.5,
  or --step) times the smallest spacing, no automatic adjustment, image sample distance 1.
- background (linear RGB) converted to sRGB.

Colour space: VTK composites the colours it is given and blends the result over the background
in the 8-bit window, i.e. in display (sRGB) values, while brickray composites in linear RGB and
encodes sRGB at the end; the default (sRGB colours, frame read back from the window) is what a
VTK user gets. The window draw also resamples the ray-cast image slightly (a textured quad with
half-texel inset coordinates, bilinear). With --linear the colours are given to VTK in linear
RGB and each PNG is built from the mapper's own 15-bit premultiplied ray-cast image,
composited over the linear background and encoded as sRGB here: brickray's convention, so the
difference left is the ray casting's own. Rendering and timing are the same in both.

Offscreen: Debian's VTK 9.1 has only vtkXOpenGLRenderWindow (no EGL/OSMesa), which needs an X
server even with SetOffScreenRendering(1). The script first probes (in a child process, since a
failed X connection aborts the process) whether an offscreen window renders in the current
environment; if not, it re-runs itself under `xvfb-run` (installing xvfb with apt-get if
needed). The ray casting of vtkFixedPointVolumeRayCastMapper is on the CPU either way; OpenGL
only draws the finished image as one textured quad.
"""
import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PY = "/usr/bin/python3"


def log(msg):
    print(msg, flush=True)


def apt_install(pkgs):
    cmd = ["apt-get", "install", "-y", "--no-install-recommends"] + pkgs
    if os.geteuid() != 0:
        if not shutil.which("sudo"):
            sys.exit(f"vtk_render: need {' '.join(pkgs)} and cannot install them (not root, no sudo)")
        cmd = ["sudo"] + cmd
    print(f"# installing {' '.join(pkgs)}", file=sys.stderr, flush=True)
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode != 0:
        # The package lists may be missing on a fresh machine.
        update = (["sudo"] if cmd[0] == "sudo" else []) + ["apt-get", "update"]
        subprocess.run(update, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if r.returncode != 0:
            sys.exit(f"vtk_render: apt-get install {' '.join(pkgs)} failed:\n{r.stderr}")


def ensure_modules():
    missing = []
    try:
        import numpy  # noqa: F401
    except ImportError:
        missing.append("python3-numpy")
    try:
        import vtkmodules  # noqa: F401
    except ImportError:
        missing.append("python3-vtk9")
    if missing:
        apt_install(missing)
        # A fresh import in this process may still see stale finder caches.
        import importlib
        importlib.invalidate_caches()


PROBE = r"""
import sys
import vtkmodules.vtkRenderingOpenGL2
from vtkmodules.vtkRenderingCore import vtkRenderWindow, vtkRenderer
w = vtkRenderWindow()
w.SetOffScreenRendering(1)
w.AddRenderer(vtkRenderer())
w.SetSize(8, 8)
w.Render()
print(w.GetClassName())
"""


def ensure_display(argv, width, height):
    """Returns a description of how the window runs; re-executes under xvfb-run if needed."""
    if os.environ.get("BRICKRAY_VTK_UNDER_XVFB"):
        return "offscreen under xvfb-run (DISPLAY=%s)" % os.environ.get("DISPLAY", "")
    try:
        r = subprocess.run([PY, "-c", PROBE], capture_output=True, text=True, timeout=120)
        if r.returncode == 0 and r.stdout.strip():
            return "offscreen, direct (DISPLAY=%s)" % os.environ.get("DISPLAY", "")
    except subprocess.TimeoutExpired:
        pass
    if not shutil.which("xvfb-run"):
        apt_install(["xvfb", "xauth"])
    env = dict(os.environ, BRICKRAY_VTK_UNDER_XVFB="1")
    screen = f"-screen 0 {max(1280, width + 64)}x{max(1024, height + 64)}x24"
    cmd = ["xvfb-run", "-a", "-s", screen, PY, os.path.abspath(__file__)] + argv
    sys.stdout.flush()
    os.execvpe("xvfb-run", cmd, env)


# --- colour ---------------------------------------------------------------------------------

def linear_to_srgb(c):
    c = min(max(float(c), 0.0), 1.0)
    return 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1.0 / 2.4) - 0.055


def srgb_to_linear(c):
    c = min(max(float(c), 0.0), 1.0)
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


VIRIDIS17 = [  # matplotlib's viridis at i/16 (sRGB), the same table brickray uses
    (0.267004, 0.004874, 0.329415), (0.282327, 0.094955, 0.417331), (0.278826, 0.175490, 0.483397),
    (0.258965, 0.251537, 0.524736), (0.229739, 0.322361, 0.545706), (0.199430, 0.387607, 0.554642),
    (0.172719, 0.448791, 0.557885), (0.149039, 0.508051, 0.557250), (0.127568, 0.566949, 0.550556),
    (0.120638, 0.625828, 0.533488), (0.157851, 0.683765, 0.501686), (0.246070, 0.738910, 0.452024),
    (0.369214, 0.788888, 0.382914), (0.515992, 0.831158, 0.294279), (0.678489, 0.863742, 0.189503),
    (0.845561, 0.887322, 0.099702), (0.993248, 0.906157, 0.143936)]


def viridis17():
    try:
        import matplotlib
        cm = matplotlib.colormaps["viridis"] if hasattr(matplotlib, "colormaps") else matplotlib.cm.get_cmap("viridis")
        return [tuple(cm(i / 16.0)[:3]) for i in range(17)]
    except Exception:
        return VIRIDIS17


def fallback_tf():
    lo, hi = 20.0, 160.0
    colors = [[lo + (hi - lo) * i / 16.0] + [srgb_to_linear(c) for c in rgb] for i, rgb in enumerate(viridis17())]
    return {"colors": colors, "opacity": [[30, 0.0], [60, 0.05], [100, 0.2], [160, 0.6]], "opacityUnitDistance": 1.0}


def piecewise(points, v):
    """brickray's evaluation: linear between points sorted by value, constant beyond the ends."""
    if v <= points[0][0]:
        return points[0][1:]
    if v >= points[-1][0]:
        return points[-1][1:]
    for a, b in zip(points, points[1:]):
        if v <= b[0]:
            if b[0] == a[0]:
                return b[1:]
            t = (v - a[0]) / (b[0] - a[0])
            return [x + (y - x) * t for x, y in zip(a[1:], b[1:])]
    return points[-1][1:]


def load_tf(args, scene_path):
    if args.tf:
        with open(args.tf) as f:
            return json.load(f), f"file {args.tf}"
    exe = args.brickray or os.path.join(ROOT, "build", "bin", "brickray")
    if os.path.isfile(exe) and os.access(exe, os.X_OK):
        try:
            r = subprocess.run([exe, "tf", scene_path], capture_output=True, text=True, timeout=120)
            if r.returncode == 0:
                return json.loads(r.stdout), f"`{exe} tf`"
        except (subprocess.TimeoutExpired, json.JSONDecodeError):
            pass
    return fallback_tf(), "fallback (viridis [20,160], opacity [[30,0],[60,0.05],[100,0.2],[160,0.6]], unit 1)"


# --- volume ---------------------------------------------------------------------------------

NRRD_TYPES = {
    "uint8": "u1", "uchar": "u1", "unsigned char": "u1", "uint8_t": "u1",
    "int8": "i1", "signed char": "i1", "char": "i1", "int8_t": "i1",
    "uint16": "u2", "ushort": "u2", "unsigned short": "u2", "uint16_t": "u2", "unsigned short int": "u2",
    "int16": "i2", "short": "i2", "signed short": "i2", "int16_t": "i2", "short int": "i2",
    "uint32": "u4", "uint": "u4", "unsigned int": "u4", "uint32_t": "u4",
    "int32": "i4", "int": "i4", "signed int": "i4", "int32_t": "i4",
    "float": "f4", "double": "f8",
}


def read_nrrd(path):
    """NRRD (attached or detached header, raw or gzip) -> (numpy array [z][y][x], spacing, origin)."""
    import gzip
    import numpy as np
    with open(path, "rb") as f:
        blob = f.read()
    head, sep, rest = blob.partition(b"\n\n")
    fields = {}
    for line in head.decode("latin-1").splitlines()[1:]:
        if line.startswith("#") or ":" not in line:
            continue
        k, v = line.split(":=" if ":=" in line else ":", 1)
        fields[k.strip().lower()] = v.strip()
    sizes = [int(s) for s in fields["sizes"].split()]
    if len(sizes) != 3:
        raise ValueError(f"{path}: only 3-D volumes (sizes: {fields['sizes']})")
    kind = NRRD_TYPES[fields["type"].lower()]
    endian = "<" if fields.get("endian", "little") == "little" else ">"
    spacing = [1.0, 1.0, 1.0]
    if "spacings" in fields:
        spacing = [float(s) for s in fields["spacings"].split()]
    elif "space directions" in fields:
        import re
        vecs = re.findall(r"\(([^)]*)\)", fields["space directions"])
        spacing = [max(abs(float(x)) for x in v.split(",")) for v in vecs]
    origin = [0.0, 0.0, 0.0]
    if "space origin" in fields:
        origin = [float(x) for x in fields["space origin"].strip("() ").split(",")]
    datafile = fields.get("data file") or fields.get("datafile")
    if datafile:
        with open(os.path.join(os.path.dirname(path), datafile), "rb") as f:
            data = f.read()
    else:
        data = rest
    enc = fields.get("encoding", "raw").lower()
    if enc in ("gzip", "gz"):
        data = gzip.decompress(data)
    elif enc != "raw":
        raise ValueError(f"{path}: encoding {enc} not supported")
    n = sizes[0] * sizes[1] * sizes[2]
    itemsize = np.dtype(kind).itemsize
    arr = np.frombuffer(data[len(data) - n * itemsize:] if not datafile else data[:n * itemsize],
                        dtype=endian + kind).reshape(sizes[2], sizes[1], sizes[0])
    return arr, spacing, origin


def read_volume(scene, scene_dir):
    import numpy as np
    vol = scene["volume"]
    path = os.path.normpath(os.path.join(scene_dir, vol["path"]))
    if path.endswith((".nhdr", ".nrrd")):
        arr, spacing, origin = read_nrrd(path)
    else:
        import re
        m = re.search(r"_(\d+)x(\d+)x(\d+)_([a-z0-9]+)\.raw$", path)
        dims = vol.get("dims") or [int(m.group(i)) for i in (1, 2, 3)]
        typ = vol.get("type") or m.group(4)
        arr = np.fromfile(path, dtype=NRRD_TYPES[typ]).reshape(dims[2], dims[1], dims[0])
        spacing, origin = [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]
    if "spacing" in vol:
        spacing = [float(s) for s in vol["spacing"]]
    if "origin" in vol:
        origin = [float(s) for s in vol["origin"]]
    return path, arr, spacing, origin


def to_vtk_image(arr, spacing, origin):
    import numpy as np
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    img = vtkImageData()
    nz, ny, nx = arr.shape
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    flat = np.ascontiguousarray(arr).reshape(-1)
    if flat.dtype.byteorder not in ("=", "|"):
        flat = flat.astype(flat.dtype.newbyteorder("="))
    va = numpy_to_vtk(flat, deep=1)
    va.SetName("scalars")
    img.GetPointData().SetScalars(va)
    return img


# --- camera ---------------------------------------------------------------------------------

def rotate(v, axis, ang):
    """Rodrigues: right-handed rotation of v about the unit axis by ang radians."""
    c, s = math.cos(ang), math.sin(ang)
    ax, ay, az = axis
    dot = ax * v[0] + ay * v[1] + az * v[2]
    cr = (ay * v[2] - az * v[1], az * v[0] - ax * v[2], ax * v[1] - ay * v[0])
    return [v[i] * c + cr[i] * s + axis[i] * dot * (1 - c) for i in range(3)]


def orbit_eyes(cam, n):
    eye, at, up = cam["eye"], cam["lookAt"], cam.get("up", [0.0, 1.0, 0.0])
    ul = math.sqrt(sum(u * u for u in up))
    axis = [u / ul for u in up]
    rel = [e - a for e, a in zip(eye, at)]
    return [[a + r for a, r in zip(at, rotate(rel, axis, 2 * math.pi * i / n))] for i in range(n)]


# --- main -----------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--orbit", type=int, default=1, help="frames of the orbit about camera.up (default 1)")
    ap.add_argument("--threads", type=int, default=0, help="mapper threads (default: all cores)")
    ap.add_argument("-o", "--output", required=True, help="output folder for frame_NNN.png")
    ap.add_argument("--tf", help="transfer function JSON as `brickray tf` prints it")
    ap.add_argument("--step", type=float, help="sample step in voxels (default: render.<mode>.step or 0.5)")
    ap.add_argument("--brickray", help="brickray executable for `brickray tf` (default: build/bin/brickray)")
    ap.add_argument("--no-png", action="store_true", help="time only, write no frames")
    ap.add_argument("--linear", action="store_true",
                    help="give VTK linear colours and build each PNG from the mapper's own 15-bit premultiplied "
                         "image, composited over the background in linear RGB and encoded as sRGB (brickray's "
                         "colour convention; bypasses the window's 8-bit display-space blend and the texture "
                         "draw); timings are the same renWin.Render()")
    args = ap.parse_args()

    with open(args.scene) as f:
        scene = json.load(f)
    width = int(scene.get("image", {}).get("width", 512))
    height = int(scene.get("image", {}).get("height", 512))

    ensure_modules()
    display = ensure_display(sys.argv[1:], width, height)

    import numpy as np  # noqa: F401
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (OpenGL2 factory overrides)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401  (ray-cast image display helper)
    from vtkmodules.vtkCommonCore import vtkVersion
    from vtkmodules.vtkCommonDataModel import vtkPiecewiseFunction
    from vtkmodules.vtkIOImage import vtkPNGWriter
    from vtkmodules.vtkRenderingCore import (vtkColorTransferFunction, vtkRenderer, vtkRenderWindow, vtkVolume,
                                             vtkVolumeProperty, vtkWindowToImageFilter)
    from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper

    scene_path = os.path.abspath(args.scene)
    vol_path, arr, spacing, origin = read_volume(scene, os.path.dirname(scene_path))
    image = to_vtk_image(arr, spacing, origin)

    render = scene.get("render", {})
    mode = render.get("mode", "dvr")
    if mode not in ("dvr", "mip"):
        sys.exit(f"vtk_render: render.mode {mode!r} not supported (dvr, mip)")
    # brickray's step key is per mode: render.dvr.step, render.mip.step (voxels, default 0.5).
    step = args.step if args.step is not None else float(render.get(mode, {}).get("step", 0.5))
    min_spacing = min(spacing)
    tf, tf_source = load_tf(args, scene_path)

    # Transfer function: resample brickray's piecewise-linear linear-RGB colours, convert to sRGB.
    cpts = sorted(([float(p[0])] + [float(x) for x in p[1:4]] for p in tf["colors"]), key=lambda p: p[0])
    opts = sorted(([float(p[0]), float(p[1])] for p in tf["opacity"]), key=lambda p: p[0])
    encode = (lambda c: min(max(float(c), 0.0), 1.0)) if args.linear else linear_to_srgb
    ctf = vtkColorTransferFunction()
    ctf.SetColorSpaceToRGB()
    ctf.ClampingOn()
    lo, hi = cpts[0][0], cpts[-1][0]
    if hi > lo:
        n = 1024
        for i in range(n + 1):
            v = lo + (hi - lo) * i / n
            ctf.AddRGBPoint(v, *[encode(c) for c in piecewise(cpts, v)])
    else:
        ctf.AddRGBPoint(lo, *[encode(c) for c in cpts[0][1:]])
    otf = vtkPiecewiseFunction()
    otf.ClampingOn()
    if mode == "mip":
        rng = (float(arr.min()), float(arr.max()))
        otf.AddPoint(min(rng[0], lo) - 1.0, 1.0)
        otf.AddPoint(max(rng[1], hi) + 1.0, 1.0)
    else:
        for v, a in opts:
            otf.AddPoint(v, a)
    unit = float(tf.get("opacityUnitDistance", min_spacing))

    prop = vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(otf)
    prop.SetScalarOpacityUnitDistance(unit)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOff()
    prop.SetDisableGradientOpacity(1)

    mapper = vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(image)
    if mode == "mip":
        mapper.SetBlendModeToMaximumIntensity()
    else:
        mapper.SetBlendModeToComposite()
    mapper.AutoAdjustSampleDistancesOff()
    mapper.LockSampleDistanceToInputSpacingOff()
    mapper.SetSampleDistance(step * min_spacing)
    mapper.SetInteractiveSampleDistance(step * min_spacing)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetMinimumImageSampleDistance(1.0)
    mapper.SetMaximumImageSampleDistance(1.0)
    threads = args.threads if args.threads > 0 else (os.cpu_count() or 1)
    mapper.SetNumberOfThreads(threads)

    volume = vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)

    bg = scene.get("background", [0.0, 0.0, 0.0])
    ren = vtkRenderer()
    ren.SetBackground(*[linear_to_srgb(c) for c in bg[:3]])
    ren.AddVolume(volume)
    win = vtkRenderWindow()
    win.SetOffScreenRendering(1)
    win.SetMultiSamples(0)
    win.AddRenderer(ren)
    win.SetSize(width, height)

    cam_desc = scene["camera"]
    cam = ren.GetActiveCamera()
    if cam_desc.get("type", "perspective") == "orthographic":
        cam.ParallelProjectionOn()
        cam.SetParallelScale(float(cam_desc["height"]) / 2.0)
    else:
        cam.ParallelProjectionOff()
        cam.SetViewAngle(float(cam_desc.get("fovy", 45.0)))
    cam.UseHorizontalViewAngleOff()
    eyes = orbit_eyes(cam_desc, max(1, args.orbit))

    def set_view(eye):
        cam.SetPosition(*eye)
        cam.SetFocalPoint(*cam_desc["lookAt"])
        cam.SetViewUp(*cam_desc.get("up", [0.0, 1.0, 0.0]))
        cam.OrthogonalizeViewUp()
        ren.ResetCameraClippingRange()

    os.makedirs(args.output, exist_ok=True)
    grab = vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.ShouldRerenderOff()  # read what the timed Render() drew, do not render again
    writer = vtkPNGWriter()
    if args.linear:
        import ctypes
        import re
        from vtkmodules.util.numpy_support import numpy_to_vtk
        from vtkmodules.vtkCommonDataModel import vtkImageData
        bg_lin = np.array([min(max(float(c), 0.0), 1.0) for c in bg[:3]])
        frame_img = vtkImageData()
        frame_img.SetDimensions(width, height, 1)

        def write_linear(path):
            rci = mapper.GetRayCastImage()
            mw, mh = rci.GetImageMemorySize()
            uw, uh = rci.GetImageInUseSize()
            ox, oy = rci.GetImageOrigin()
            vw, vh = rci.GetImageViewportSize()
            if (vw, vh) != (width, height):
                sys.exit(f"vtk_render: ray-cast image viewport {vw}x{vh}, expected {width}x{height}")
            addr = int(re.match(r"_([0-9a-fA-F]+)_p_", rci.GetImage()).group(1), 16)
            buf = (ctypes.c_ushort * (mw * mh * 4)).from_address(addr)
            # Premultiplied RGBA, 15-bit fixed point (VTKKW_FP_SCALE = 32767), rows bottom first.
            rgba = np.ctypeslib.as_array(buf).reshape(mh, mw, 4)[:uh, :uw].astype(np.float64) / 32767.0
            lin = np.tile(bg_lin, (height, width, 1))
            y0, y1, x0, x1 = max(oy, 0), min(oy + uh, height), max(ox, 0), min(ox + uw, width)
            sub = rgba[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
            lin[y0:y1, x0:x1] = sub[..., :3] + lin[y0:y1, x0:x1] * (1.0 - sub[..., 3:4])
            lin = np.clip(lin, 0.0, 1.0)
            srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1.0 / 2.4) - 0.055)
            u8 = np.ascontiguousarray(np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8).reshape(-1, 3))
            frame_img.GetPointData().SetScalars(numpy_to_vtk(u8, deep=1))
            writer.SetInputData(frame_img)
            writer.SetFileName(path)
            writer.Write()
    else:
        writer.SetInputConnection(grab.GetOutputPort())

    set_view(eyes[0])
    t0 = time.perf_counter()
    win.Render()  # warm-up: builds the mapper's tables and min/max volume; not timed
    warm_ms = (time.perf_counter() - t0) * 1e3

    log(f"# vtk {vtkVersion.GetVTKVersion()} vtkFixedPointVolumeRayCastMapper, render window "
        f"{win.GetClassName()} {display}, {width}x{height}")
    log(f"# volume {vol_path} dims {list(reversed(arr.shape))} {arr.dtype} spacing {spacing} origin {origin}")
    log(f"# mode {mode}, threads {mapper.GetNumberOfThreads()}, sample distance {mapper.GetSampleDistance()} "
        f"(step {step} voxels), image sample distance {mapper.GetImageSampleDistance()}, "
        f"auto-adjust {mapper.GetAutoAdjustSampleDistances()}, interpolation linear, shading off")
    log(f"# transfer function: {tf_source}; opacity unit distance {unit}; colours given to VTK in "
        + ("linear RGB, PNG from the mapper's ray-cast image composited in linear RGB" if args.linear
           else "sRGB, PNG read back from the render window"))
    log(f"# warm-up render {warm_ms:.1f} ms")

    times = []
    for i, eye in enumerate(eyes):
        set_view(eye)
        t0 = time.perf_counter()
        win.Render()
        ms = (time.perf_counter() - t0) * 1e3
        times.append(ms)
        log(f"frame {i} {ms:.2f}")
        if not args.no_png:
            path = os.path.join(args.output, f"frame_{i:03d}.png")
            if args.linear:
                write_linear(path)
            else:
                grab.Modified()
                writer.SetFileName(path)
                writer.Write()
    log(f"median {statistics.median(times):.2f}")


if __name__ == "__main__":
    main()
