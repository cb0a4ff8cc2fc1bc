// particlesim view: draws the frames the server streams (particlesim/viewer/stream.py) with
// WebGL point sprites, and sends the controls (particlesim/viewer/protocol.py).
//
// A frame's sections go to the GPU as they arrive: one buffer upload per frame, positions as
// normalised uint16 vertex attributes, colour as a normalised byte, headings as signed bytes.
// No per-particle loop runs in JavaScript, so a 1M-particle frame costs a copy and a draw.
// window.viewer exposes the state and a few helpers for the browser tests.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const V = (window.viewer = {
    info: null, frame: null, serial: null, color: null, mode: "view", paused: false, ended: false,
    framesReceived: 0, framesDrawn: 0, bytes: 0, fps: 0, lastReply: null, lastError: null, grid: null,
    frameIndex: 0, playing: false, collider: null,
    // ?bench=1: every fetch brings a whole frame (no "have"), as fast as the page takes them
    bench: params.get("bench") === "1",
    // ?draw=0: take and upload frames without drawing them (what the transfer alone costs)
    noDraw: params.get("draw") === "0",
    targetFps: Number(params.get("fps") || 30),
  });

  // -- small linear algebra (column-major 4x4, as WebGL wants) --------------------------------
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => Math.sqrt(dot(a, a));
  const unit = (a) => { const l = norm(a) || 1; return scale(a, 1 / l); };

  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
  }
  function lookAt(eye, target, up) {
    const z = unit(sub(eye, target)), x = unit(cross(up, z)), y = cross(z, x);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
      -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
  }

  // -- the camera: orbit around a target, "up" against the scene's gravity ----------------------
  const cam = { target: [0, 0, 0], dist: 4, yaw: 0.7, pitch: 0.35, fov: (40 * Math.PI) / 180, up: [0, 1, 0], e1: [1, 0, 0], e2: [0, 0, 1] };
  function setUp(up) {
    cam.up = unit(up);
    const any = Math.abs(cam.up[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
    cam.e1 = unit(cross(cam.up, any));
    cam.e2 = cross(cam.e1, cam.up);
  }
  function eye() {
    const c = Math.cos(cam.pitch), h = add(scale(cam.e1, Math.cos(cam.yaw) * c), scale(cam.e2, Math.sin(cam.yaw) * c));
    return add(cam.target, scale(add(h, scale(cam.up, Math.sin(cam.pitch))), cam.dist));
  }
  function frameCamera(lo, hi) {
    cam.target = scale(add(lo, hi), 0.5);
    const diag = norm(sub(hi, lo)) || 1;
    cam.dist = (0.5 * diag) / Math.sin(cam.fov / 2) * 1.02;
  }
  // world-space right and up of the screen, and world units per pixel at distance d
  function screenAxes() {
    const z = unit(sub(eye(), cam.target)), x = unit(cross(cam.up, z)), y = cross(z, x);
    return { right: x, upv: y, fwd: scale(z, -1) };
  }
  const perPixel = (d) => (2 * d * Math.tan(cam.fov / 2)) / Math.max(canvas.height, 1);

  // -- WebGL ------------------------------------------------------------------------------------
  const canvas = $("view");
  const glOpts = { antialias: false, preserveDrawingBuffer: true, alpha: false };
  const gl = canvas.getContext("webgl2", glOpts) || canvas.getContext("webgl", glOpts);
  V.webgl = gl ? (typeof WebGL2RenderingContext !== "undefined" && gl instanceof WebGL2RenderingContext ? 2 : 1) : 0;
  if (!gl) { showError("this browser has no WebGL: the viewer cannot draw"); return; }

  const RAMP = `
    vec3 ramp(float x) {  // Google's Turbo colour map (polynomial fit), 0.08 .. 0.95 of it
      x = 0.08 + 0.87 * clamp(x, 0.0, 1.0);
      vec4 v4 = vec4(1.0, x, x * x, x * x * x); vec2 v2 = v4.zw * v4.z;
      return vec3(dot(v4, vec4(0.13572138, 4.61539260, -42.66032258, 132.13108234)) + dot(v2, vec2(-152.94239396, 59.28637943)),
                  dot(v4, vec4(0.09140261, 2.19418839, 4.84296658, -14.18503333)) + dot(v2, vec2(4.27729857, 2.82956604)),
                  dot(v4, vec4(0.10667330, 12.64194608, -60.58204836, 110.36276771)) + dot(v2, vec2(-89.90310912, 27.34824973)));
    }`;
  const PARTICLE_VS = `
    attribute vec3 a_q; attribute float a_c; attribute vec3 a_h;
    uniform mat4 u_view, u_proj; uniform vec3 u_lo, u_ext;
    uniform float u_radius, u_pixels, u_maxPoint, u_glyph, u_hasColor;
    varying vec3 v_col; varying vec2 v_dir; varying float v_glyph;
    ${RAMP}
    void main() {
      vec3 w = u_lo + a_q * u_ext;
      vec4 e = u_view * vec4(w, 1.0);
      gl_Position = u_proj * e;
      float s = 2.0 * u_radius * u_pixels / max(-e.z, 1e-6) * (u_glyph > 0.5 ? 2.5 : 1.0);
      gl_PointSize = clamp(s, 2.0, u_maxPoint);
      v_col = u_hasColor > 0.5 ? clamp(ramp(a_c), 0.0, 1.0) : vec3(0.72, 0.76, 0.84);
      vec2 d = (u_view * vec4(a_h, 0.0)).xy;
      v_dir = dot(d, d) > 1e-8 ? normalize(d) : vec2(1.0, 0.0);
      v_glyph = u_glyph;
    }`;
  const PARTICLE_FS = `
    precision mediump float;
    varying vec3 v_col; varying vec2 v_dir; varying float v_glyph;
    void main() {
      vec2 p = gl_PointCoord * 2.0 - 1.0; p.y = -p.y;
      if (v_glyph > 0.5) {          // a dart pointing along the heading, seen on screen
        float a = dot(p, v_dir), b = dot(p, vec2(-v_dir.y, v_dir.x));
        if (a < -0.75 || a > 0.95 || abs(b) > (0.95 - a) * 0.42) discard;
        gl_FragColor = vec4(v_col * (0.55 + 0.45 * (a + 0.75) / 1.7), 1.0);
        return;
      }
      float r2 = dot(p, p);
      if (r2 > 1.0) discard;        // a sphere: lit as if its normal were (p, sqrt(1 - |p|^2))
      vec3 n = vec3(p, sqrt(1.0 - r2)), L = normalize(vec3(0.45, 0.6, 0.65));
      float d = max(dot(n, L), 0.0), s = pow(max(reflect(-L, n).z, 0.0), 24.0);
      gl_FragColor = vec4(v_col * (0.2 + 0.8 * d) + 0.3 * s, 1.0);
    }`;
  const LINE_VS = `attribute vec3 a_p; uniform mat4 u_view, u_proj;
    void main() { gl_Position = u_proj * u_view * vec4(a_p, 1.0); }`;
  const LINE_FS = `precision mediump float; uniform vec4 u_color; void main() { gl_FragColor = u_color; }`;
  const BALL_VS = `attribute vec2 a_corner; uniform mat4 u_view, u_proj; uniform vec3 u_center; uniform float u_r;
    varying vec2 v_p;
    void main() { vec4 e = u_view * vec4(u_center, 1.0); e.xy += a_corner * u_r; v_p = a_corner; gl_Position = u_proj * e; }`;
  const BALL_FS = `precision mediump float; varying vec2 v_p; uniform vec3 u_color;
    void main() {
      float r2 = dot(v_p, v_p); if (r2 > 1.0) discard;
      vec3 n = vec3(v_p, sqrt(1.0 - r2)); float d = max(dot(n, normalize(vec3(0.45, 0.6, 0.65))), 0.0);
      gl_FragColor = vec4(u_color * (0.25 + 0.75 * d), 0.6);
    }`;

  function program(vs, fs, attribs) {
    const p = gl.createProgram();
    for (const [src, type] of [[vs, gl.VERTEX_SHADER], [fs, gl.FRAGMENT_SHADER]]) {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("shader: " + gl.getShaderInfoLog(s));
      gl.attachShader(p, s);
    }
    attribs.forEach((a, i) => gl.bindAttribLocation(p, i, a));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error("program: " + gl.getProgramInfoLog(p));
    const u = {};
    const nu = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < nu; i++) { const name = gl.getActiveUniform(p, i).name; u[name] = gl.getUniformLocation(p, name); }
    return { p, u };
  }
  const P = program(PARTICLE_VS, PARTICLE_FS, ["a_q", "a_c", "a_h"]);
  const L = program(LINE_VS, LINE_FS, ["a_p"]);
  const B = program(BALL_VS, BALL_FS, ["a_corner"]);
  const frameBuf = gl.createBuffer(), boxBuf = gl.createBuffer(), quadBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, quadBuf);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  const maxPoint = gl.getParameter(gl.ALIASED_POINT_SIZE_RANGE)[1];
  let boxVerts = 0;

  function setBox(lo, hi) {
    const c = [];
    for (let i = 0; i < 8; i++) c.push([i & 1 ? hi[0] : lo[0], i & 2 ? hi[1] : lo[1], i & 4 ? hi[2] : lo[2]]);
    const v = [];
    for (let i = 0; i < 8; i++) for (const b of [1, 2, 4]) if (!(i & b)) v.push(...c[i], ...c[i | b]);
    gl.bindBuffer(gl.ARRAY_BUFFER, boxBuf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(v), gl.STATIC_DRAW);
    boxVerts = v.length / 3;
  }

  // -- frames -----------------------------------------------------------------------------------
  // the layout of particlesim/viewer/stream.py
  const FLAG_COLOR = 1, FLAG_HEADING = 2, FLAG_COLLIDER = 4, FLAG_PAUSED = 8, FLAG_PLAYBACK = 16;
  const pad4 = (k) => (4 - (k % 4)) % 4;
  function parseFrame(buf) {
    const d = new DataView(buf);
    if (buf.byteLength < 96 || d.getUint32(0, true) !== 0x31565350) throw new Error("not a particlesim frame");
    const f32 = (o) => d.getFloat32(o, true);
    const f = {
      hsize: d.getUint32(4, true), n: d.getUint32(8, true), flags: d.getUint32(12, true),
      step: d.getFloat64(16, true), time: d.getFloat64(24, true),
      lo: [f32(32), f32(36), f32(40)], hi: [f32(44), f32(48), f32(52)], crange: [f32(56), f32(60)],
      collider: [f32(64), f32(68), f32(72), f32(76)], radius: f32(80), serial: d.getUint32(84, true),
      rate: d.getFloat64(88, true), bytes: buf.byteLength,
    };
    f.paused = !!(f.flags & FLAG_PAUSED);
    f.posOffset = f.hsize;
    let off = f.hsize + 6 * f.n;
    off += pad4(off);
    f.colorOffset = f.flags & FLAG_COLOR ? off : -1;
    if (f.flags & FLAG_COLOR) off += f.n + pad4(f.n);
    f.headingOffset = f.flags & FLAG_HEADING ? off : -1;
    if (f.flags & FLAG_HEADING) off += 3 * f.n + pad4(3 * f.n);
    if (off > buf.byteLength) throw new Error(`frame of ${f.n} particles is truncated`);
    return f;
  }
  V.parseFrame = parseFrame;

  function takeFrame(buf) {
    const f = parseFrame(buf);
    gl.bindBuffer(gl.ARRAY_BUFFER, frameBuf);
    gl.bufferData(gl.ARRAY_BUFFER, new Uint8Array(buf), gl.DYNAMIC_DRAW);
    V.frame = f;
    V.serial = f.serial;
    V.paused = f.paused;
    V.bytes = f.bytes;
    V.framesReceived++;
    if (f.flags & FLAG_COLLIDER && !dragging) V.collider = { center: f.collider.slice(0, 3), radius: f.collider[3] };
    fpsCount++;
    hud();
    dirty = true;
  }

  let fpsCount = 0, fpsT0 = performance.now();
  setInterval(() => {
    const t = performance.now();
    V.fps = (fpsCount * 1000) / (t - fpsT0);
    fpsCount = 0; fpsT0 = t;
    $("fps").textContent = V.fps.toFixed(1);
  }, 1000);

  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  async function pump() {
    while (!V.ended) {
      const t0 = performance.now();
      try {
        let url = `/frame?color=${encodeURIComponent(V.color || "none")}`;
        if (V.serial !== null && !V.bench) url += `&have=${V.serial}`;
        if (V.info.mode === "playback") url += `&frame=${V.frameIndex}`;
        const r = await fetch(url, { cache: "no-store" });
        if (r.status === 200) takeFrame(await r.arrayBuffer());
        else if (r.status !== 204) showError((await r.json()).error);
      } catch (e) {
        if (e instanceof TypeError) { ended(); break; }  // the server is gone
        showError(String(e.message || e));
      }
      const wait = V.bench ? 0 : 1000 / V.targetFps - (performance.now() - t0);
      await sleep(Math.max(0, wait));
    }
  }

  // -- drawing ----------------------------------------------------------------------------------
  let dirty = true;
  function resize() {
    const w = canvas.clientWidth | 0, h = canvas.clientHeight | 0;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; dirty = true; }
  }
  function draw() {
    resize();
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.078, 0.086, 0.106, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    const view = lookAt(eye(), cam.target, cam.up);
    const proj = perspective(cam.fov, canvas.width / Math.max(canvas.height, 1), cam.dist * 0.01, cam.dist * 10);
    if (boxVerts) {
      gl.useProgram(L.p);
      gl.uniformMatrix4fv(L.u.u_view, false, view);
      gl.uniformMatrix4fv(L.u.u_proj, false, proj);
      gl.uniform4f(L.u.u_color, 0.45, 0.5, 0.6, 1);
      gl.bindBuffer(gl.ARRAY_BUFFER, boxBuf);
      gl.enableVertexAttribArray(0);
      gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
      gl.drawArrays(gl.LINES, 0, boxVerts);
    }
    const f = V.frame;
    if (f && f.n && !V.noDraw) {
      gl.useProgram(P.p);
      gl.uniformMatrix4fv(P.u.u_view, false, view);
      gl.uniformMatrix4fv(P.u.u_proj, false, proj);
      gl.uniform3fv(P.u.u_lo, f.lo);
      gl.uniform3fv(P.u.u_ext, sub(f.hi, f.lo));
      const r = f.radius > 0 ? f.radius : 0.004 * norm(sub(f.hi, f.lo));
      gl.uniform1f(P.u.u_radius, r);
      gl.uniform1f(P.u.u_pixels, (canvas.height / 2) / Math.tan(cam.fov / 2));
      gl.uniform1f(P.u.u_maxPoint, maxPoint);
      gl.uniform1f(P.u.u_glyph, f.headingOffset >= 0 ? 1 : 0);
      gl.uniform1f(P.u.u_hasColor, f.colorOffset >= 0 ? 1 : 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, frameBuf);
      gl.enableVertexAttribArray(0);
      gl.vertexAttribPointer(0, 3, gl.UNSIGNED_SHORT, true, 6, f.posOffset);
      if (f.colorOffset >= 0) { gl.enableVertexAttribArray(1); gl.vertexAttribPointer(1, 1, gl.UNSIGNED_BYTE, true, 1, f.colorOffset); }
      else { gl.disableVertexAttribArray(1); gl.vertexAttrib1f(1, 0.5); }
      if (f.headingOffset >= 0) { gl.enableVertexAttribArray(2); gl.vertexAttribPointer(2, 3, gl.BYTE, true, 3, f.headingOffset); }
      else { gl.disableVertexAttribArray(2); gl.vertexAttrib3f(2, 0, 0, 0); }
      gl.drawArrays(gl.POINTS, 0, f.n);
      gl.disableVertexAttribArray(1); gl.disableVertexAttribArray(2);
      V.framesDrawn++;
    }
    if (V.collider && V.collider.radius > 0) {
      gl.useProgram(B.p);
      gl.enable(gl.BLEND);
      gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
      gl.uniformMatrix4fv(B.u.u_view, false, view);
      gl.uniformMatrix4fv(B.u.u_proj, false, proj);
      gl.uniform3fv(B.u.u_center, V.collider.center);
      gl.uniform1f(B.u.u_r, V.collider.radius);
      gl.uniform3fv(B.u.u_color, V.mode === "move" ? [1.0, 0.45, 0.85] : [0.95, 0.4, 0.3]);
      gl.bindBuffer(gl.ARRAY_BUFFER, quadBuf);
      gl.enableVertexAttribArray(0);
      gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      gl.disable(gl.BLEND);
    }
  }
  function loop() {
    if (dirty) { dirty = false; draw(); }
    requestAnimationFrame(loop);
  }
  // for the tests: non-background pixels and a checksum of what is on the canvas now
  V.pixelStats = function () {
    draw();
    const w = canvas.width, h = canvas.height, px = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
    let lit = 0, sum = 0;
    for (let i = 0; i < px.length; i += 4) {
      const v = px[i] + px[i + 1] + px[i + 2];
      if (Math.abs(px[i] - 20) + Math.abs(px[i + 1] - 22) + Math.abs(px[i + 2] - 27) > 12) lit++;
      sum = (sum * 31 + v) >>> 0;
    }
    return { lit, checksum: sum, width: w, height: h };
  };

  // -- the HUD ----------------------------------------------------------------------------------
  function rampRGB(x) {  // the shader's ramp, for the legend
    x = 0.08 + 0.87 * Math.min(Math.max(x, 0), 1);
    const v4 = [1, x, x * x, x * x * x], v2 = [v4[2] * v4[2], v4[3] * v4[2]];
    const d4 = (a) => a[0] * v4[0] + a[1] * v4[1] + a[2] * v4[2] + a[3] * v4[3], d2 = (a) => a[0] * v2[0] + a[1] * v2[1];
    return [d4([0.13572138, 4.6153926, -42.66032258, 132.13108234]) + d2([-152.94239396, 59.28637943]),
      d4([0.09140261, 2.19418839, 4.84296658, -14.18503333]) + d2([4.27729857, 2.82956604]),
      d4([0.1066733, 12.64194608, -60.58204836, 110.36276771]) + d2([-89.90310912, 27.34824973])]
      .map((c) => Math.round(255 * Math.min(Math.max(c, 0), 1)));
  }
  (function legend() {
    const c = $("ramp"), g = c.getContext("2d");
    for (let i = 0; i < c.width; i++) { g.fillStyle = `rgb(${rampRGB(i / (c.width - 1)).join(",")})`; g.fillRect(i, 0, 1, c.height); }
  })();
  const fmt = (x) => (Math.abs(x) >= 1e4 || (Math.abs(x) < 1e-2 && x !== 0) ? x.toExponential(2) : x.toPrecision(3));
  const kb = (b) => (b >= 1 << 20 ? (b / (1 << 20)).toFixed(2) + " MiB" : (b / 1024).toFixed(1) + " KiB");
  function hud() {
    const f = V.frame, playback = V.info && V.info.mode === "playback";
    if (f) {
      $("step").textContent = String(f.step);
      $("time").textContent = fmt(f.time);
      $("n").textContent = f.n.toLocaleString("en");
      $("bytes").textContent = kb(f.bytes);
      $("rate").textContent = f.rate.toFixed(1);
      $("cmin").textContent = f.colorOffset >= 0 ? fmt(f.crange[0]) : "";
      $("cmax").textContent = f.colorOffset >= 0 ? fmt(f.crange[1]) : "";
      if (playback) { $("frame").value = String(V.frameIndex); $("frameno").textContent = `${V.frameIndex} / ${V.info.n_frames - 1}`; }
    }
    const s = $("state");
    const label = V.ended ? "ended" : playback ? (V.playing ? "playing" : "stopped") : V.paused ? "paused" : "running";
    s.textContent = label;
    s.className = "tag " + (V.ended ? "ended" : label === "paused" || label === "stopped" ? "paused" : "running");
    const m = $("mode");
    m.textContent = V.mode;
    m.className = "tag" + (V.mode === "move" ? " move" : "");
    canvas.className = V.mode === "move" ? "move" : "";
  }
  function showError(msg) {
    V.lastError = msg;
    const e = $("error");
    e.textContent = msg;
    e.hidden = false;
    clearTimeout(showError.t);
    showError.t = setTimeout(() => { e.hidden = true; }, 8000);
  }
  function ended() {
    V.ended = true;
    hud();
  }

  // -- controls ---------------------------------------------------------------------------------
  async function send(body) {
    try {
      const r = await fetch("/control", { method: "POST", headers: { "Content-Type": "application/json" }, body });
      const reply = await r.json();
      V.lastReply = reply;
      if (!reply.ok) showError(reply.error);
      return { status: r.status, reply };
    } catch (e) {
      ended();
      return { status: 0, reply: { ok: false, error: String(e) } };
    }
  }
  V.sendRaw = send;   // the tests send malformed bodies through the page
  V.control = async function (cmd) {
    const { reply } = await send(JSON.stringify(cmd));
    if (reply.ok) {
      if ("paused" in reply) V.paused = reply.paused;
      if (reply.tunables) setSliders(reply.tunables);
      if (reply.grid) showGrid(reply.grid);
      if (reply.info) setInfo(reply.info, false);
      if (reply.collider && !dragging) V.collider = reply.collider;
      hud();
    }
    return reply;
  };
  function showGrid(d) {
    V.grid = d;
    const top = Math.max(...d.histogram, 1);
    const lines = [`${d.cells} cells, ${d.particles} particles, step ${d.step}`, `${d.empty} empty, max ${d.max_per_cell} per cell`,
      `${d.mean_occupied.toFixed(2)} per occupied cell`, d.source, ""];
    d.histogram.forEach((h, k) => { if (h) lines.push(`${String(k).padStart(3)} ${String(h).padStart(8)} ${"#".repeat(Math.max(1, Math.round((24 * h) / top)))}`); });
    const g = $("grid");
    g.textContent = lines.join("\n");
    g.hidden = false;
  }
  function setSliders(t) {
    const box = $("sliders");
    for (const [name, p] of Object.entries(t)) {
      let row = box.querySelector(`[data-name="${name}"]`);
      if (!row) {
        row = document.createElement("label");
        row.dataset.name = name;
        row.innerHTML = `<span class="name"></span> <input type="range" min="0" max="1000" step="1"> <span class="val"></span>`;
        row.querySelector(".name").textContent = p.label || name;
        const input = row.querySelector("input");
        let timer = null;
        input.addEventListener("input", () => {
          const q = row._p, v = q.min + ((q.max - q.min) * Number(input.value)) / 1000;
          row.querySelector(".val").textContent = fmt(v);
          clearTimeout(timer);
          timer = setTimeout(() => V.control({ cmd: "set", name, value: v }), 60);
        });
        box.appendChild(row);
      }
      row._p = p;
      const span = p.max - p.min;
      row.querySelector("input").value = String(span > 0 ? Math.round((1000 * (p.value - p.min)) / span) : 0);
      row.querySelector(".val").textContent = fmt(p.value);
    }
  }
  function setInfo(info, first) {
    V.info = info;
    $("title").textContent = info.mode === "playback" ? info.file.split("/").pop() : `${info.scene} (${info.model})`;
    if (first) {
      setUp(info.up);
      frameCamera(info.box.lo, info.box.hi);
      setBox(info.box.lo, info.box.hi);
      const sel = $("color");
      for (const c of [...info.colorings, "none"]) { const o = document.createElement("option"); o.value = o.textContent = c; sel.appendChild(o); }
      V.color = info.default_color;
      sel.value = V.color;
      sel.addEventListener("change", () => { V.color = sel.value; V.serial = null; });
      if (info.mode === "playback") timeline(info);
    }
    $("sliders").innerHTML = "";
    setSliders(info.tunables || {});
    V.collider = info.collider;
    dirty = true;
  }
  function setMode(m) {
    if (m === "move" && !(V.info && V.info.movable_collider)) { showError("move mode: this scene has no collider sphere (try the cube_collider scene)"); return; }
    V.mode = m;
    hud();
    dirty = true;
  }
  V.setMode = setMode;
  function nextColor() {
    const c = [...V.info.colorings, "none"], i = (c.indexOf(V.color) + 1) % c.length;
    V.color = c[i];
    $("color").value = V.color;
    V.serial = null;
  }

  // playback: the timeline owns the frame index
  function timeline(info) {
    $("timeline").hidden = false;
    const range = $("frame");
    range.max = String(Math.max(info.n_frames - 1, 0));
    range.addEventListener("input", () => { V.frameIndex = Number(range.value); hud(); });
    $("play").addEventListener("click", () => togglePlay());
    let last = performance.now(), acc = 0;
    setInterval(() => {
      const t = performance.now(), dt = (t - last) / 1000;
      last = t;
      if (!V.playing) return;
      acc += dt * 10 * Number($("speed").value);   // 10 frames per second at 1x
      while (acc >= 1) {
        acc -= 1;
        if (V.frameIndex + 1 < info.n_frames) V.frameIndex++;
        else if ($("loop").checked) V.frameIndex = 0;
        else { V.playing = false; $("play").textContent = "play"; break; }
      }
      hud();
    }, 25);
  }
  function togglePlay() {
    V.playing = !V.playing;
    $("play").textContent = V.playing ? "stop" : "play";
    hud();
  }

  document.addEventListener("keydown", (e) => {
    if (e.target && (e.target.tagName === "SELECT" || (e.target.tagName === "INPUT" && e.target.type !== "range"))) return;
    if (!V.info) return;
    const playback = V.info.mode === "playback";
    let handled = true;
    switch (e.key) {
      case " ": if (playback) togglePlay(); else V.control({ cmd: "pause" }); break;
      case "Enter":
        if (playback) { V.playing = false; V.frameIndex = Math.min(V.frameIndex + 1, V.info.n_frames - 1); hud(); }
        else V.control({ cmd: "step" });
        break;
      case "q": V.control({ cmd: "quit" }).then(() => ended()); break;
      case "v": setMode("view"); break;
      case "m": setMode("move"); break;
      case "d": V.control({ cmd: "dump_grid" }); break;
      case "r": V.control({ cmd: "reset" }); break;
      case "c": nextColor(); break;
      default: handled = false;
    }
    if (handled) e.preventDefault();
  });

  // -- the mouse: orbit, pan, zoom; in move mode, drag the collider in the screen plane ---------
  let drag = null, dragging = false, colliderInFlight = false, colliderNext = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    const what = V.mode === "move" && V.collider && e.button === 0 ? "collider" : e.button === 2 || e.shiftKey ? "pan" : "orbit";
    drag = { x: e.clientX, y: e.clientY, what };
    dragging = what === "collider";
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    const ax = screenAxes();
    if (drag.what === "orbit") {
      cam.yaw -= dx * 0.008;
      cam.pitch = Math.min(1.55, Math.max(-1.55, cam.pitch + dy * 0.008));
    } else if (drag.what === "pan") {
      const k = perPixel(cam.dist);
      cam.target = add(cam.target, add(scale(ax.right, -dx * k), scale(ax.upv, dy * k)));
    } else {
      const c = V.collider.center, depth = dot(sub(c, eye()), ax.fwd), k = perPixel(Math.max(depth, 1e-6));
      V.collider.center = add(c, add(scale(ax.right, dx * k), scale(ax.upv, -dy * k)));
      moveCollider(V.collider.center.slice());
    }
    dirty = true;
  });
  const endDrag = () => { drag = null; dragging = false; };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); cam.dist *= Math.exp(e.deltaY * 0.001); dirty = true; }, { passive: false });
  // one collider message in flight; the latest position waits for it
  async function moveCollider(center) {
    if (colliderInFlight) { colliderNext = center; return; }
    colliderInFlight = true;
    await V.control({ cmd: "collider", center });
    colliderInFlight = false;
    if (colliderNext) { const c = colliderNext; colliderNext = null; moveCollider(c); }
  }
  V.camera = cam;
  // CSS pixel position of a world point on the canvas (the tests aim drags with it)
  V.project = function (w) {
    const view = lookAt(eye(), cam.target, cam.up);
    const proj = perspective(cam.fov, canvas.width / Math.max(canvas.height, 1), cam.dist * 0.01, cam.dist * 10);
    const m = (M, v) => [0, 1, 2, 3].map((i) => M[i] * v[0] + M[4 + i] * v[1] + M[8 + i] * v[2] + M[12 + i] * v[3]);
    const c = m(proj, m(view, [w[0], w[1], w[2], 1]));
    const r = canvas.getBoundingClientRect();
    return [r.left + ((c[0] / c[3] + 1) / 2) * r.width, r.top + ((1 - c[1] / c[3]) / 2) * r.height];
  };
  V.redraw = () => { dirty = true; };
  V.colliderBusy = () => colliderInFlight || colliderNext !== null;

  // -- start ------------------------------------------------------------------------------------
  fetch("/info", { cache: "no-store" }).then((r) => r.json()).then((info) => {
    setInfo(info, true);
    hud();
    requestAnimationFrame(loop);
    pump();
    V.ready = true;
  }).catch((e) => showError("cannot reach the server: " + e));
})();
