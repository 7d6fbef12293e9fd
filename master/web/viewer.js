// brickray's browser viewer: one WebSocket session with the master (master/web_gateway.h has
// the protocol). JPEG frames while the view moves, a lossless PNG frame once it settles; orbit,
// pan, zoom, modes, a transfer-function editor over the dataset's histogram, time steps,
// stats, saving a frame and recording an orbit or a time series as WebM. Plain JavaScript, no
// build step, nothing fetched from elsewhere.
'use strict';
(() => {
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const token = params.get('token') || '';
  const withToken = (path) => path + (path.includes('?') ? '&' : '?') + (token ? 'token=' + encodeURIComponent(token) : '');
  const canvas = $('frame');
  const ctx2d = canvas.getContext('2d');

  const S = {
    datasets: [], dataset: null, hist: null,
    camera: null, home: null,
    mode: 'dvr', iso: 0, isoMethod: 'marmitt', muLog: -3, slice: { axis: 'z', index: 0 },
    tf: { colormap: 'viridis', range: [0, 1], opacity: [] },
    timestep: 0, width: 640, height: 480, progressive: false,
    ws: null, open: false, hasScene: false,
    nextRequest: 1, outstanding: new Map(), dirty: false,
    encoding: 'png', moving: false, settleTimer: 0, playing: 0,
    sent: 0, acked: 0, version: 0,
    lastFrame: null, lastPng: null, frames: 0, frameTimes: [], latency: 0, waiters: [],
    recording: false, fatal: null,
  };

  // ----- vectors ------------------------------------------------------------------------------
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const mul = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const len = (a) => Math.sqrt(dot(a, a));
  const norm = (a) => mul(a, 1 / len(a));
  // Rodrigues: v rotated by angle about unit axis k.
  const rotate = (v, k, angle) => {
    const c = Math.cos(angle), s = Math.sin(angle);
    return add(add(mul(v, c), mul(cross(k, v), s)), mul(k, dot(k, v) * (1 - c)));
  };

  // ----- messages -----------------------------------------------------------------------------
  function showMessage(text) {
    const m = $('message');
    m.textContent = text;
    m.hidden = false;
    clearTimeout(showMessage.timer);
    showMessage.timer = setTimeout(() => { m.hidden = true; }, 8000);
  }
  function send(obj) {
    if (!S.open) return false;
    S.ws.send(JSON.stringify(obj));
    if (!('frame' in obj)) S.sent++;
    return true;
  }

  // ----- the scene ----------------------------------------------------------------------------
  function renderObject() {
    const r = { mode: S.mode, iso: null, xray: null, slices: null, lod: S.progressive ? { wait: 'resident' } : null };
    if (S.mode === 'iso') r.iso = { values: [S.iso], method: S.isoMethod };
    if (S.mode === 'xray') r.xray = { muScale: Math.pow(10, S.muLog) };
    if (S.mode === 'slice') r.slices = [{ axis: S.slice.axis, index: S.slice.index }];
    return r;
  }
  // The whole scene as the master holds it (volume.path is the dataset's name here; the master
  // puts its own store there).
  function fullScene() {
    const c = S.camera;
    const render = renderObject();
    for (const k of Object.keys(render)) if (render[k] === null) delete render[k];
    return {
      volume: { path: S.dataset.name, timestep: S.timestep },
      camera: { type: 'perspective', eye: c.eye, lookAt: c.lookAt, up: c.up, fovy: c.fovy },
      image: { width: S.width, height: S.height },
      transferFunction: { colormap: S.tf.colormap, range: S.tf.range, opacity: S.tf.opacity },
      render,
      background: [0, 0, 0],
    };
  }
  function sendScene() {
    const scene = fullScene();
    scene.render = renderObject();  // null removes the other modes' keys (merge patch)
    if (send({ scene, dataset: S.dataset.name })) S.hasScene = true;
  }
  function sendView() {
    const c = S.camera;
    send({ view: { eye: c.eye, lookAt: c.lookAt, up: c.up, fovy: c.fovy, timestep: S.timestep } });
  }
  function setEncoding(enc) {
    if (S.encoding === enc) return;
    S.encoding = enc;
    const jq = Math.max(1, Math.min(100, parseInt($('jpegQuality').value, 10) || 80));
    send({ quality: enc === 'jpeg' ? { encoding: 'jpeg', jpegQuality: jq } : { encoding: 'png' } });
  }

  // Keeps at most two requests out: a change made while two are out is asked for when one
  // comes back (the master drops what it cannot show in time).
  function requestFrame() {
    if (!S.open || !S.hasScene) return;
    if (S.outstanding.size >= 2) { S.dirty = true; return; }
    const id = S.nextRequest++;
    S.outstanding.set(id, performance.now());
    S.dirty = false;
    send({ frame: id });
  }
  function answered(id) {
    for (const k of [...S.outstanding.keys()]) if (k <= id) S.outstanding.delete(k);
    if (S.dirty) requestFrame();
  }

  // The view moved: JPEG until it rests for 200 ms, then a PNG frame.
  function moved() {
    if (!S.recording) setEncoding('jpeg');
    sendView();
    requestFrame();
    clearTimeout(S.settleTimer);
    S.settleTimer = setTimeout(settle, 200);
  }
  function settle() {
    if (S.moving || S.playing) return;
    setEncoding('png');
    requestFrame();
  }
  function changed() {  // anything but the camera
    sendScene();
    if (S.playing || S.moving) requestFrame(); else { setEncoding('png'); requestFrame(); }
  }

  // ----- frames -------------------------------------------------------------------------------
  async function onFrame(buf) {
    const dv = new DataView(buf);
    const n = dv.getUint32(0, true);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
    const bytes = new Uint8Array(buf, 4 + n);
    const sentAt = S.outstanding.get(header.request);
    answered(header.request);
    if (header.superseded) return;
    if (sentAt !== undefined) S.latency = performance.now() - sentAt;
    const type = header.encoding === 'jpeg' ? 'image/jpeg' : 'image/png';
    const bitmap = await createImageBitmap(new Blob([bytes], { type }));
    if (canvas.width !== header.width || canvas.height !== header.height) {
      canvas.width = header.width;
      canvas.height = header.height;
    }
    ctx2d.drawImage(bitmap, 0, 0);
    bitmap.close();
    const frame = { header, bytes, at: performance.now() };
    S.lastFrame = frame;
    if (header.encoding === 'png' && !header.refining) S.lastPng = frame;
    S.frames++;
    S.frameTimes.push(frame.at);
    while (S.frameTimes.length && frame.at - S.frameTimes[0] > 1000) S.frameTimes.shift();
    drawStats(frame);
    S.waiters = S.waiters.filter((w) => !w(frame));
  }
  function drawStats(f) {
    const h = f.header, s = h.stats || {};
    const bricks = (s.levelBricks || []).join(' ');
    $('stats').textContent =
      `fps ${S.frameTimes.length} · latency ${S.latency.toFixed(0)} ms\n` +
      `${h.encoding} ${h.width}×${h.height} · ${(f.bytes.length / 1024).toFixed(1)} KiB${h.refining ? ' · refining' : ''}\n` +
      `render ${(s.renderMs || 0).toFixed(1)} ms · encode ${(s.encodeMs || 0).toFixed(1)} ms\n` +
      `tiles ${s.tiles} (re-issued ${s.tilesReissued}) · workers ${s.workers}\n` +
      `bricks by level ${bricks || '-'} · complete ${((s.completeness ?? 1) * 100).toFixed(0)}%\n` +
      `time step ${S.timestep} · scene v${h.version} · dropped ${h.dropped}` +
      (s.quality ? `\nquality ${s.quality}` : '');
  }
  // Resolves with the first lossless frame showing every change sent so far.
  function settledFrame() {
    return new Promise((resolve) => {
      const wait = () => {
        if (S.acked < S.sent) { setTimeout(wait, 5); return; }
        const version = S.version;
        S.waiters.push((f) => {
          if (f.header.encoding === 'png' && !f.header.refining && f.header.version >= version) { resolve(f); return true; }
          return false;
        });
        setEncoding('png');
        requestFrame();
      };
      wait();
    });
  }

  // ----- the session socket -------------------------------------------------------------------
  function connect() {
    const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + withToken('/session');
    const ws = new WebSocket(url);
    ws.binaryType = 'arraybuffer';
    S.ws = ws;
    ws.onopen = () => {
      S.open = true;
      S.encoding = 'png';
      S.outstanding.clear();
      sendScene();
      requestFrame();
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== 'string') { onFrame(ev.data); return; }
      const m = JSON.parse(ev.data);
      if ('ack' in m) { S.acked++; S.version = m.ack; return; }
      if ('error' in m) {
        if (m.fatal) { S.fatal = m.error; return; }
        if ('request' in m) answered(m.request); else S.acked++;
        showMessage(m.error);
      }
    };
    ws.onclose = () => {
      const was = S.open;
      S.open = false;
      S.hasScene = false;
      S.sent = S.acked = 0;
      if (S.fatal) {
        showMessage(S.fatal + ' (trying again in 10 s)');
        S.fatal = null;
        setTimeout(connect, 10000);
        return;
      }
      showMessage(was ? 'the session with the master ended; reconnecting…' : 'cannot open a session with the master (is the token right?)');
      setTimeout(connect, 2000);
    };
  }

  // ----- camera -------------------------------------------------------------------------------
  function homeCamera(d) {
    const lo = d.bounds[0], hi = d.bounds[1];
    const center = mul(add(lo, hi), 0.5);
    const diag = len(sub(hi, lo)) || 1;
    const dir = norm([1, -1.2, 0.8]);
    return { eye: add(center, mul(dir, diag * 1.9)), lookAt: center, up: [0, 0, 1], fovy: 30 };
  }
  function orbit(dx, dy) {
    const c = S.camera;
    const up = norm(c.up);
    let v = sub(c.eye, c.lookAt);
    v = rotate(v, up, -dx * 0.01);
    const right = norm(cross(mul(v, -1), up));
    const v2 = rotate(v, right, -dy * 0.01);
    if (Math.abs(dot(norm(v2), up)) < 0.995) v = v2;  // not over the pole
    c.eye = add(c.lookAt, v);
  }
  function pan(dx, dy) {
    const c = S.camera;
    const f = norm(sub(c.lookAt, c.eye));
    const r = norm(cross(f, c.up));
    const u = cross(r, f);
    const scale = (2 * len(sub(c.eye, c.lookAt)) * Math.tan((c.fovy * Math.PI) / 360)) / canvas.clientHeight;
    const move = add(mul(r, -dx * scale), mul(u, dy * scale));
    c.eye = add(c.eye, move);
    c.lookAt = add(c.lookAt, move);
  }
  function zoom(factor) {
    const c = S.camera;
    c.eye = add(c.lookAt, mul(sub(c.eye, c.lookAt), factor));
  }

  let drag = null;
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  canvas.addEventListener('pointerdown', (e) => {
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2 };
    S.moving = true;
    canvas.classList.add('dragging');
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (dx === 0 && dy === 0) return;
    if (drag.pan) pan(dx, dy); else orbit(dx, dy);
    moved();
  });
  const endDrag = () => {
    if (!drag) return;
    drag = null;
    S.moving = false;
    canvas.classList.remove('dragging');
    clearTimeout(S.settleTimer);
    S.settleTimer = setTimeout(settle, 200);
  };
  canvas.addEventListener('pointerup', endDrag);
  canvas.addEventListener('pointercancel', endDrag);
  canvas.addEventListener('wheel', (e) => {
    e.preventDefault();
    zoom(Math.exp(Math.max(-1, Math.min(1, e.deltaY * 0.001))));
    moved();
  }, { passive: false });
  $('reset').onclick = () => { S.camera = JSON.parse(JSON.stringify(S.home)); moved(); };

  // ----- transfer-function editor -------------------------------------------------------------
  const tfc = $('tf'), tctx = tfc.getContext('2d');
  const MAPS = {  // a few stops of each map, for the strip under the editor only
    grayscale: [[0, 0, 0], [1, 1, 1]],
    viridis: [[0.267, 0.005, 0.329], [0.229, 0.322, 0.546], [0.128, 0.567, 0.551], [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]],
    'cool-warm': [[0.23, 0.299, 0.754], [0.865, 0.865, 0.865], [0.706, 0.016, 0.15]],
  };
  const tfX = (v) => ((v - S.tf.range[0]) / (S.tf.range[1] - S.tf.range[0])) * tfc.width;
  const tfV = (x) => S.tf.range[0] + (x / tfc.width) * (S.tf.range[1] - S.tf.range[0]);
  const plotH = () => tfc.height - 12;
  function drawTf() {
    const w = tfc.width, h = plotH();
    tctx.clearRect(0, 0, w, tfc.height);
    if (S.hist) {
      const counts = S.hist.counts, peak = Math.log1p(Math.max(...counts));
      const [b0, b1] = S.hist.binRange, bw = (b1 - b0) / counts.length;
      tctx.fillStyle = '#3b4049';
      counts.forEach((c, i) => {
        const bh = (Math.log1p(c) / peak) * h;
        const x0 = tfX(b0 + i * bw), x1 = tfX(b0 + (i + 1) * bw);
        tctx.fillRect(x0, h - bh, Math.max(1, x1 - x0 + 0.5), bh);
      });
    }
    const stops = MAPS[S.tf.colormap] || MAPS.grayscale;
    const grad = tctx.createLinearGradient(0, 0, w, 0);
    stops.forEach((c, i) => grad.addColorStop(i / (stops.length - 1), `rgb(${c.map((x) => Math.round(x * 255)).join(',')})`));
    tctx.fillStyle = grad;
    tctx.fillRect(0, h + 2, w, 10);
    tctx.strokeStyle = '#e8c547';
    tctx.beginPath();
    S.tf.opacity.forEach(([v, a], i) => {
      const x = tfX(v), y = h - a * h;
      if (i === 0) tctx.moveTo(x, y); else tctx.lineTo(x, y);
    });
    tctx.stroke();
    tctx.fillStyle = '#e8c547';
    for (const [v, a] of S.tf.opacity) {
      tctx.beginPath();
      tctx.arc(tfX(v), h - a * h, 5, 0, 2 * Math.PI);
      tctx.fill();
    }
  }
  function tfPos(e) {
    const r = tfc.getBoundingClientRect();
    return [((e.clientX - r.left) * tfc.width) / r.width, ((e.clientY - r.top) * tfc.height) / r.height];
  }
  function nearestPoint(x, y) {
    let best = -1, bestD = 10;
    S.tf.opacity.forEach(([v, a], i) => {
      const d = Math.hypot(tfX(v) - x, plotH() - a * plotH() - y);
      if (d < bestD) { best = i; bestD = d; }
    });
    return best;
  }
  let tfDrag = -1, tfQueued = false;
  function tfChanged() {
    drawTf();
    if (tfQueued) return;
    tfQueued = true;
    requestAnimationFrame(() => { tfQueued = false; changed(); });
  }
  tfc.addEventListener('pointerdown', (e) => {
    const [x, y] = tfPos(e);
    tfDrag = nearestPoint(x, y);
    if (tfDrag >= 0) { tfc.setPointerCapture(e.pointerId); S.moving = true; setEncoding('jpeg'); }
  });
  tfc.addEventListener('pointermove', (e) => {
    if (tfDrag < 0) return;
    const [x, y] = tfPos(e);
    const pts = S.tf.opacity;
    const lo = tfDrag > 0 ? pts[tfDrag - 1][0] : S.tf.range[0];
    const hi = tfDrag < pts.length - 1 ? pts[tfDrag + 1][0] : S.tf.range[1];
    pts[tfDrag] = [Math.min(hi, Math.max(lo, tfV(x))), Math.min(1, Math.max(0, (plotH() - y) / plotH()))];
    tfChanged();
  });
  tfc.addEventListener('pointerup', () => {
    if (tfDrag < 0) return;
    tfDrag = -1;
    S.moving = false;
    clearTimeout(S.settleTimer);
    S.settleTimer = setTimeout(settle, 200);
  });
  tfc.addEventListener('dblclick', (e) => {
    const [x, y] = tfPos(e);
    const v = tfV(x), a = Math.min(1, Math.max(0, (plotH() - y) / plotH()));
    const pts = S.tf.opacity;
    let i = 0;
    while (i < pts.length && pts[i][0] < v) i++;
    pts.splice(i, 0, [v, a]);
    tfChanged();
  });
  tfc.addEventListener('contextmenu', (e) => {
    e.preventDefault();
    const [x, y] = tfPos(e);
    const i = nearestPoint(x, y);
    if (i >= 0 && S.tf.opacity.length > 1) { S.tf.opacity.splice(i, 1); tfChanged(); }
  });
  $('colormap').onchange = (e) => { S.tf.colormap = e.target.value; tfChanged(); };

  // ----- modes --------------------------------------------------------------------------------
  function showMode() {
    for (const m of ['iso', 'xray', 'slice']) document.querySelector('.for-' + m).hidden = S.mode !== m;
    document.querySelector('.for-tf').hidden = !(S.mode === 'dvr' || S.mode === 'slice' || S.mode === 'mip');
    $('isoOut').textContent = S.iso.toPrecision(4);
    $('muOut').textContent = Math.pow(10, S.muLog).toExponential(1);
    $('sliceOut').textContent = S.slice.index;
  }
  $('mode').onchange = (e) => { S.mode = e.target.value; showMode(); changed(); };
  $('iso').oninput = (e) => { S.iso = parseFloat(e.target.value); showMode(); changed(); };
  $('isoMethod').onchange = (e) => { S.isoMethod = e.target.value; changed(); };
  $('muScale').oninput = (e) => { S.muLog = parseFloat(e.target.value); showMode(); changed(); };
  $('sliceAxis').onchange = (e) => { S.slice.axis = e.target.value; setSliceRange(); changed(); };
  $('sliceIndex').oninput = (e) => { S.slice.index = parseInt(e.target.value, 10); showMode(); changed(); };
  function setSliceRange() {
    const n = S.dataset.dims['xyz'.indexOf(S.slice.axis)];
    $('sliceIndex').max = n - 1;
    S.slice.index = Math.min(S.slice.index, n - 1);
    $('sliceIndex').value = S.slice.index;
    showMode();
  }
  $('progressive').onchange = (e) => { S.progressive = e.target.checked; changed(); };
  $('size').onchange = (e) => {
    [S.width, S.height] = e.target.value.split('x').map(Number);
    changed();
  };

  // ----- time ---------------------------------------------------------------------------------
  function setTimestep(t) {
    S.timestep = t;
    $('time').value = t;
    $('timeOut').textContent = t;
  }
  $('time').oninput = (e) => { setTimestep(parseInt(e.target.value, 10)); moved(); };
  $('play').onclick = () => {
    if (S.playing) {
      clearInterval(S.playing);
      S.playing = 0;
      $('play').textContent = 'play';
      settle();
      return;
    }
    const fps = Math.max(0.5, Math.min(60, parseFloat($('fps').value) || 4));
    $('play').textContent = 'pause';
    S.playing = setInterval(() => {
      setTimestep((S.timestep + 1) % S.dataset.timesteps);
      setEncoding('jpeg');
      sendView();
      requestFrame();
    }, 1000 / fps);
  };

  // ----- save and record ----------------------------------------------------------------------
  function download(blob, name) {
    const a = $('download');
    a.href = URL.createObjectURL(blob);
    a.download = name;
    a.textContent = name;
    a.hidden = false;
    a.click();
  }
  $('save').onclick = async () => {
    const f = await settledFrame();
    download(new Blob([f.bytes], { type: 'image/png' }), `brickray-${S.dataset.name}-t${S.timestep}.png`);
  };
  // Renders `n` lossless frames, step(i) setting up each, into a WebM at the chosen fps.
  async function record(n, step, name) {
    if (typeof MediaRecorder === 'undefined') { showMessage('this browser cannot record video (no MediaRecorder)'); return null; }
    S.recording = true;
    const fps = Math.max(0.5, Math.min(60, parseFloat($('fps').value) || 4));
    const stream = canvas.captureStream(0);
    const track = stream.getVideoTracks()[0];
    const rec = new MediaRecorder(stream, { mimeType: 'video/webm' });
    const chunks = [];
    rec.ondataavailable = (e) => { if (e.data.size) chunks.push(e.data); };
    const stopped = new Promise((r) => { rec.onstop = r; });
    rec.start();
    for (let i = 0; i < n; i++) {
      step(i);
      sendView();
      await settledFrame();
      track.requestFrame();
      await new Promise((r) => setTimeout(r, 1000 / fps));
    }
    rec.stop();
    await stopped;
    S.recording = false;
    const blob = new Blob(chunks, { type: 'video/webm' });
    download(blob, name);
    return blob;
  }
  $('recOrbit').onclick = () => {
    const n = Math.max(2, parseInt($('recFrames').value, 10) || 36);
    const start = JSON.parse(JSON.stringify(S.camera));
    return record(n, (i) => {
      const v = rotate(sub(start.eye, start.lookAt), norm(start.up), (2 * Math.PI * i) / n);
      S.camera.eye = add(start.lookAt, v);
    }, `brickray-${S.dataset.name}-orbit.webm`);
  };
  $('recTime').onclick = () => {
    const n = S.dataset.timesteps;
    return record(n, (i) => setTimestep(i), `brickray-${S.dataset.name}-time.webm`);
  };

  // ----- start --------------------------------------------------------------------------------
  async function loadDataset(d) {
    S.dataset = d;
    S.home = homeCamera(d);
    S.camera = JSON.parse(JSON.stringify(S.home));
    $('time').max = Math.max(0, d.timesteps - 1);
    setTimestep(0);
    const r = await fetch(withToken('/api/histogram?dataset=' + encodeURIComponent(d.name)));
    const h = await r.json();
    if (!r.ok) { showMessage(h.error); S.hist = null; } else S.hist = h;
    const [lo, hi] = S.hist ? S.hist.range : [0, 1];
    const span = hi - lo;
    S.tf.range = [lo, hi];
    S.tf.opacity = [[lo + 0.1 * span, 0], [lo + 0.5 * span, 0.15], [hi, 0.6]];
    S.iso = lo + 0.3 * span;
    $('iso').min = lo; $('iso').max = hi; $('iso').step = span / 1000; $('iso').value = S.iso;
    S.slice.index = Math.floor(d.dims[2] / 2);
    setSliceRange();
    showMode();
    drawTf();
  }
  async function start() {
    const r = await fetch(withToken('/api/datasets'));
    const j = await r.json();
    if (!r.ok) { showMessage(j.error); return; }
    S.datasets = j.datasets;
    const sel = $('dataset');
    for (const d of S.datasets) sel.add(new Option(`${d.name} (${d.dims.join('×')}, ${d.timesteps} t)`, d.name));
    sel.onchange = async () => {
      await loadDataset(S.datasets.find((d) => d.name === sel.value));
      changed();
    };
    const wanted = params.get('dataset');
    const first = S.datasets.find((d) => d.name === wanted) || S.datasets[0];
    sel.value = first.name;
    await loadDataset(first);
    connect();
  }

  // For scripts and tests: the state, the scene as the master holds it, the last lossless frame.
  window.brickray = {
    state: S,
    scene: fullScene,
    settledFrame,
    lastPngBase64: () => {
      if (!S.lastPng) return null;
      let s = '';
      const b = S.lastPng.bytes;
      for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
      return btoa(s);
    },
    recordOrbit: (n) => { $('recFrames').value = n; return $('recOrbit').onclick(); },
  };
  start().catch((e) => showMessage(String(e)));
})();
